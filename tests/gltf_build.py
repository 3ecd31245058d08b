"""A small glTF 2.0 character the tests build themselves with pygltflib (nothing downloaded).

Scene: node "head" → a UV sphere (radius 1) with a PNG checker texture (material "skin"), three named
morph targets — ``jawOpen`` (dense), ``smile`` (a **sparse** accessor moving a few vertices) and
``wide`` (dense) — and ``mesh.weights`` defaults [0.5, 0, 0] (non-zero, as real files have); node
"eye" (translated, scaled) → a box in plain red (material "red") with int16 positions scaled by the
node (``KHR_mesh_quantization``) and normalised uint16 texture coordinates on the sphere.

:func:`expected` returns the arrays the reader should give back, in world coordinates.
"""
from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np
import pygltflib as G

EYE_T = np.array([0.3, 0.2, 0.9])
EYE_S = 1.0 / 2000  # int16 box corners at ±200 → ±0.1
SPARSE = np.array([3, 17, 40, 41])


def sphere(rows: int = 10, cols: int = 16):
    """(V, 3) positions, (V, 2) uv, (T, 3) triangles of a UV sphere (CCW seen from outside)."""
    th = np.linspace(0, np.pi, rows + 1)
    ph = np.linspace(0, 2 * np.pi, cols + 1)
    t, p = np.meshgrid(th, ph, indexing="ij")
    pos = np.stack([np.sin(t) * np.sin(p), np.cos(t), np.sin(t) * np.cos(p)], -1).reshape(-1, 3)
    uv = np.stack([p / (2 * np.pi), t / np.pi], -1).reshape(-1, 2)
    tris = []
    for r in range(rows):
        for c in range(cols):
            a, b = r * (cols + 1) + c, (r + 1) * (cols + 1) + c
            tris += [[a, b, a + 1], [a + 1, b, b + 1]]
    return pos, uv, np.array(tris)


def targets(pos: np.ndarray):
    """Deltas (3, V, 3) of jawOpen, smile (non-zero only at SPARSE), wide."""
    jaw = np.zeros_like(pos)
    low = pos[:, 1] < 0
    jaw[low, 1] = -0.3 * -pos[low, 1]
    smile = np.zeros_like(pos)
    smile[SPARSE] = [[0.05, 0.1, 0.0], [-0.05, 0.1, 0.0], [0.02, 0.05, 0.01], [0.0, -0.04, 0.02]]
    wide = np.zeros_like(pos)
    wide[:, 0] = 0.2 * pos[:, 0]
    return np.stack([jaw, smile, wide])


BOX = np.array([[x, y, z] for x in (-200, 200) for y in (-200, 200) for z in (-200, 200)], np.int16)
BOX_TRIS = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                     [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


def checker() -> np.ndarray:
    """The 8×8 RGB texture: blue / yellow squares of 2 pixels."""
    img = np.zeros((8, 8, 3), np.uint8)
    cells = (np.add.outer(np.arange(8) // 2, np.arange(8) // 2) % 2).astype(bool)
    img[cells] = (40, 80, 220)
    img[~cells] = (230, 210, 40)
    return img


def build(path: Path, with_targets: bool = True, texture: str = "png", meshopt: bool = False) -> Path:
    """Write the test character to ``path`` (.glb). ``texture``: "png", "basisu" (a KTX2 stand-in);
    ``meshopt``: the head's positions and triangles in EXT_meshopt_compression buffer views."""
    blob = bytearray()
    views: list[G.BufferView] = []
    accessors: list[G.Accessor] = []

    def add_view(data: bytes, stride: int | None = None) -> int:
        while len(blob) % 4:
            blob.append(0)
        views.append(G.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data), byteStride=stride))
        blob.extend(data)
        return len(views) - 1

    def add_packed(arr: np.ndarray, mode: str) -> int:
        import meshopt as mo

        rows = arr.reshape(arr.shape[0], -1) if mode == "ATTRIBUTES" else arr.ravel()
        packed = mo.encode_gltf_buffer(rows, mode)
        stride = rows.dtype.itemsize * (rows.shape[1] if mode == "ATTRIBUTES" else 1)
        k = add_view(packed)
        v = views[k]
        views[k] = G.BufferView(buffer=1, byteOffset=0, byteLength=arr.nbytes, extensions={
            "EXT_meshopt_compression": {"buffer": 0, "byteOffset": v.byteOffset, "byteLength": v.byteLength,
                                        "byteStride": stride, "mode": mode, "count": rows.shape[0]}})
        return k

    def add_acc(arr: np.ndarray, ctype: int, kind: str, normalized: bool = False, minmax: bool = False,
                sparse=None, packed: str | None = None) -> int:
        view = None if arr is None else (add_packed(arr, packed) if packed else add_view(arr.tobytes()))
        count = sparse[2] if arr is None else arr.shape[0]
        acc = G.Accessor(bufferView=view, componentType=ctype, count=count, type=kind, normalized=normalized)
        if minmax:
            acc.min, acc.max = arr.min(0).tolist(), arr.max(0).tolist()
        if sparse is not None:
            idx, vals, _ = sparse
            acc.sparse = G.Sparse(count=len(idx), indices=G.AccessorSparseIndices(
                bufferView=add_view(idx.astype("<u2").tobytes()), componentType=G.UNSIGNED_SHORT),
                values=G.AccessorSparseValues(bufferView=add_view(vals.astype("<f4").tobytes())))
        accessors.append(acc)
        return len(accessors) - 1

    pos, uv, tris = sphere()
    deltas = targets(pos)
    p_acc = add_acc(pos.astype("<f4"), G.FLOAT, G.VEC3, minmax=True, packed="ATTRIBUTES" if meshopt else None)
    uv_acc = add_acc(np.round(uv * 65535).astype("<u2"), G.UNSIGNED_SHORT, G.VEC2, normalized=True)
    i_acc = add_acc(tris.astype("<u2").ravel(), G.UNSIGNED_SHORT, G.SCALAR, packed="TRIANGLES" if meshopt else None)
    head_targets = []
    if with_targets:
        jaw = add_acc(deltas[0].astype("<f4"), G.FLOAT, G.VEC3, minmax=True)
        smile = add_acc(None, G.FLOAT, G.VEC3, sparse=(SPARSE, deltas[1][SPARSE], len(pos)))
        wide = add_acc(deltas[2].astype("<f4"), G.FLOAT, G.VEC3, minmax=True)
        head_targets = [{"POSITION": jaw}, {"POSITION": smile}, {"POSITION": wide}]
    box_acc = add_acc(BOX, G.SHORT, G.VEC3, minmax=True)
    box_i = add_acc(BOX_TRIS.astype("<u2").ravel(), G.UNSIGNED_SHORT, G.SCALAR)

    if texture == "png":
        _, png = cv2.imencode(".png", cv2.cvtColor(checker(), cv2.COLOR_RGB2BGR))
        image = G.Image(bufferView=add_view(png.tobytes()), mimeType="image/png")
        tex = G.Texture(source=0)
    else:
        image = G.Image(bufferView=add_view(b"\xabKTX 20\xbb\r\n\x1a\n" + bytes(64)), mimeType="image/ktx2")
        tex = G.Texture(extensions={"KHR_texture_basisu": {"source": 0}})
    materials = [
        G.Material(name="skin", pbrMetallicRoughness=G.PbrMetallicRoughness(
            baseColorFactor=[1.0, 1.0, 1.0, 1.0], baseColorTexture=G.TextureInfo(index=0))),
        G.Material(name="red", pbrMetallicRoughness=G.PbrMetallicRoughness(baseColorFactor=[0.8, 0.1, 0.1, 1.0])),
    ]
    head = G.Mesh(name="head", primitives=[G.Primitive(
        attributes=G.Attributes(POSITION=p_acc, TEXCOORD_0=uv_acc), indices=i_acc, material=0,
        targets=head_targets)])
    if with_targets:
        head.weights = [0.5, 0.0, 0.0]
        head.extras = {"targetNames": ["jawOpen", "smile", "wide"]}
    eye = G.Mesh(name="eye", primitives=[G.Primitive(attributes=G.Attributes(POSITION=box_acc), indices=box_i,
                                                     material=1)])
    used = ["KHR_mesh_quantization"] + (["KHR_texture_basisu"] if texture != "png" else []) + \
        (["EXT_meshopt_compression"] if meshopt else [])
    gltf = G.GLTF2(
        asset=G.Asset(version="2.0"), scene=0, scenes=[G.Scene(nodes=[0])],
        nodes=[G.Node(name="root", children=[1, 2]), G.Node(name="head", mesh=0),
               G.Node(name="eye", mesh=1, translation=EYE_T.tolist(), scale=[EYE_S] * 3)],
        meshes=[head, eye], materials=materials, textures=[tex], images=[image],
        accessors=accessors, bufferViews=views, buffers=[G.Buffer(byteLength=len(blob))],
        extensionsUsed=used, extensionsRequired=used[:1] + used[2 if texture != "png" else 1:])
    if meshopt:
        fallback = sum(v.byteLength for v in views if v.buffer == 1)
        gltf.buffers.append(G.Buffer(byteLength=fallback, extensions={"EXT_meshopt_compression": {"fallback": True}}))
    write_glb(path, gltf.to_json(), bytes(blob))
    return Path(path)


def write_glb(path: Path, text: str, blob: bytes) -> None:
    """A GLB container by hand (pygltflib's save_binary merges buffers, which meshopt's fallback must not)."""
    js = text.encode() + b" " * (-len(text.encode()) % 4)
    bn = blob + b"\0" * (-len(blob) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(bn), 0x004E4942) + bn
    Path(path).write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)


def expected():
    """What the reader should return: head (positions, uv, targets) and the eye box in world units."""
    pos, uv, tris = sphere()
    return {"head_positions": pos, "head_uv": uv, "head_triangles": tris, "head_targets": targets(pos),
            "eye_positions": BOX.astype(np.float64) * EYE_S + EYE_T, "checker": checker()}

