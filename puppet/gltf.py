"""Read a glTF 2.0 character (``.glb`` / ``.gltf``) into numpy arrays: meshes, morph targets, materials.

Pure: no OpenGL here (the renderer, :mod:`lipcap.puppet.scene`, is the one place that touches GL).
pygltflib parses the JSON; this module decodes what it leaves as bytes and indices:

- every mesh primitive the default scene reaches, with its node's world transform applied
  (positions by the matrix, normals by its inverse transpose, morph deltas by its linear part);
- ``POSITION`` / ``NORMAL`` / ``TEXCOORD_n`` / ``COLOR_0`` and morph-target deltas from dense and
  **sparse** accessors, interleaved buffer views (``byteStride``) included;
- normalised integer attributes and the integer positions of ``KHR_mesh_quantization``;
- ``EXT_meshopt_compression`` buffer views, through PyPI ``meshopt`` where installed;
- base-colour factors and PNG/JPEG base-colour textures (``KHR_texture_transform`` applied to
  the texture coordinates); a texture that cannot be decoded here (``KHR_texture_basisu``'s KTX2,
  a missing image) leaves the base colour, with a warning in :attr:`GltfModel.warnings`.

Coordinates are glTF's: right-handed, +Y up, +Z towards the viewer, in the file's units (metres
by the spec). Morph weights blend as ``position = base + Σ_j w_j · delta_j`` per primitive; target
``j`` of a mesh is named by ``mesh.extras.targetNames[j]`` and targets of the same name in several
meshes move together.
"""
from __future__ import annotations

import base64
import json
import struct
import warnings as warnings_module
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from lipcap.errors import FileFormatError

MAX_FILE_BYTES = 512 * 2**20  # a head is a few MB; a 2 GB "character" is a mistake, refused unread
MAX_VERTICES = 200_000  # per character, all primitives together (the display blends them every frame)

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
              5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
# Extensions whose absence of support changes no geometry we read, or that we handle.
_HANDLED = {"KHR_mesh_quantization", "EXT_meshopt_compression", "KHR_texture_transform",
            "KHR_texture_basisu", "KHR_materials_unlit", "KHR_materials_emissive_strength",
            "KHR_materials_specular", "KHR_materials_ior", "KHR_materials_variants"}
_GLB_MAGIC, _JSON_CHUNK, _BIN_CHUNK = b"glTF", 0x4E4F534A, 0x004E4942


@dataclass(frozen=True)
class Material:
    """What the renderer needs of a glTF material.

    ``base_colour`` (4,) linear RGBA factor; ``texture`` (H, W, 4) uint8 RGBA, top row first, or
    None; ``unlit`` for ``KHR_materials_unlit`` (colour as is, no lighting).
    """

    name: str
    base_colour: np.ndarray
    texture: np.ndarray | None = None
    unlit: bool = False
    double_sided: bool = False


@dataclass(frozen=True)
class Primitive:
    """One drawable piece in world coordinates.

    Attributes
    ----------
    positions : (V, 3) float32
    normals : (V, 3) float32, unit length (computed from the faces where the file has none)
    uv : (V, 2) float32 or None
        Texture coordinates of the base-colour texture, transform applied; (0, 0) = the image's
        top-left corner, as glTF has it.
    colours : (V, 4) float32 or None
        ``COLOR_0``, linear RGBA.
    indices : (T, 3) uint32
        Triangles (strips and fans are unrolled).
    targets : (M, V, 3) float32
        Morph deltas of the positions, world frame; M = the mesh's target count (0 for none).
    target_normals : (M, V, 3) float32
        Morph deltas of the normals (from the file, else estimated from the moved faces).
    target_names : tuple of M str
    material : int
        Index into :attr:`GltfModel.materials`.
    """

    name: str
    positions: np.ndarray
    normals: np.ndarray
    uv: np.ndarray | None
    colours: np.ndarray | None
    indices: np.ndarray
    targets: np.ndarray
    target_normals: np.ndarray
    target_names: tuple[str, ...]
    material: int


@dataclass(frozen=True)
class GltfModel:
    """A whole file: its primitives, materials, named targets and what could not be read."""

    primitives: list[Primitive]
    materials: list[Material]
    target_names: tuple[str, ...]  # over all meshes, first-seen order
    default_weights: dict[str, float]  # the file's mesh/node ``weights`` (not used as the rest pose)
    warnings: list[str] = field(default_factory=list)

    @property
    def n_vertices(self) -> int:
        return sum(p.positions.shape[0] for p in self.primitives)


def _read_container(path: Path, max_bytes: int):
    """(json dict, GLB BIN chunk or None) of a .glb or .gltf file."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise FileFormatError(f"{path}: file not found") from None
    if path.is_dir():
        raise FileFormatError(f"{path}: is a folder, not a glTF file")
    if size > max_bytes:
        raise FileFormatError(f"{path}: {size / 2**20:.0f} MiB is larger than the {max_bytes / 2**20:.0f} MiB "
                              "a character may be (export the head alone, or decimate it)")
    data = path.read_bytes()
    if data[:4] == _GLB_MAGIC:
        if len(data) < 20:
            raise FileFormatError(f"{path}: truncated GLB header")
        _, version, length = struct.unpack_from("<4sII", data)
        if version != 2:
            raise FileFormatError(f"{path}: GLB version {version}; only glTF 2.0 is read")
        if length > len(data):
            raise FileFormatError(f"{path}: GLB says {length} bytes, the file has {len(data)} (truncated)")
        chunks, off = {}, 12
        while off + 8 <= length:
            clen, ctype = struct.unpack_from("<II", data, off)
            if off + 8 + clen > length:
                raise FileFormatError(f"{path}: a GLB chunk runs past the end of the file (truncated)")
            chunks.setdefault(ctype, data[off + 8: off + 8 + clen])
            off += 8 + clen + (-clen % 4)
        if _JSON_CHUNK not in chunks:
            raise FileFormatError(f"{path}: GLB without a JSON chunk")
        text, blob = chunks[_JSON_CHUNK], chunks.get(_BIN_CHUNK)
    else:
        text, blob = data, None
    try:
        doc = json.loads(text.decode("utf-8").rstrip(" \0"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise FileFormatError(f"{path}: not a glTF file (neither GLB nor glTF JSON)") from None
    if not isinstance(doc, dict) or not str(doc.get("asset", {}).get("version", "")).startswith("2"):
        raise FileFormatError(f"{path}: not a glTF 2.0 file (no asset.version 2.x)")
    return doc, blob


def _node_matrix(node) -> np.ndarray:
    if node.matrix is not None:
        return np.asarray(node.matrix, np.float64).reshape(4, 4).T  # column-major in the file
    t = np.eye(4)
    if node.translation is not None:
        t[:3, 3] = node.translation
    r = np.eye(4)
    if node.rotation is not None:
        x, y, z, w = node.rotation
        r[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    s = np.eye(4)
    if node.scale is not None:
        s[0, 0], s[1, 1], s[2, 2] = node.scale
    return t @ r @ s


class _Decoder:
    """Buffers, buffer views and accessors of one file, decoded on demand and cached."""

    def __init__(self, gltf, blob: bytes | None, base: Path) -> None:
        self.g, self.blob, self.base = gltf, blob, base
        self._buffers: dict[int, bytes] = {}
        self._views: dict[int, bytes] = {}

    def buffer(self, i: int) -> bytes:
        if i not in self._buffers:
            b = self.g.buffers[i]
            if b.uri is None:
                if (b.extensions or {}).get("EXT_meshopt_compression", {}).get("fallback"):
                    raise FileFormatError(f"{self.base}: buffer {i} is only a meshopt fallback (no data)")
                if self.blob is None:
                    raise FileFormatError(f"{self.base}: buffer {i} has no uri and there is no GLB binary chunk")
                data = self.blob
            elif b.uri.startswith("data:"):
                try:
                    data = base64.b64decode(b.uri.split(",", 1)[1])
                except (IndexError, ValueError):
                    raise FileFormatError(f"{self.base}: buffer {i}: a damaged data: URI") from None
            else:
                p = self.base.parent / unquote(b.uri)
                try:
                    data = p.read_bytes()
                except OSError as exc:
                    raise FileFormatError(f"{self.base}: buffer {i} ({b.uri}) cannot be read: {exc}") from None
            if len(data) < (b.byteLength or 0):
                raise FileFormatError(f"{self.base}: buffer {i} has {len(data)} bytes, needs {b.byteLength}")
            self._buffers[i] = data
        return self._buffers[i]

    def view(self, i: int) -> bytes:
        if i not in self._views:
            v = self.g.bufferViews[i]
            mo = (v.extensions or {}).get("EXT_meshopt_compression")
            if mo is not None:
                self._views[i] = self._meshopt(i, mo)
            else:
                buf, off = self.buffer(v.buffer), v.byteOffset or 0
                if off + v.byteLength > len(buf):
                    raise FileFormatError(f"{self.base}: buffer view {i} runs past its buffer")
                self._views[i] = buf[off: off + v.byteLength]
        return self._views[i]

    def _meshopt(self, i: int, ext: dict) -> bytes:
        try:
            import meshopt
        except ImportError:
            raise FileFormatError(
                f"{self.base}: compressed with EXT_meshopt_compression; install the meshopt package "
                "(pip install meshopt==0.1.0, Python >= 3.11) or export without compression") from None
        buf, off = self.buffer(ext["buffer"]), ext.get("byteOffset", 0)
        src = buf[off: off + ext["byteLength"]]
        try:
            out = meshopt.decode_gltf_buffer(src, ext["count"], ext["byteStride"], ext["mode"],
                                             ext.get("filter", "NONE"))
        except Exception as exc:  # noqa: BLE001 - the decoder reports damage as plain exceptions
            raise FileFormatError(f"{self.base}: buffer view {i}: meshopt cannot decode it ({exc})") from None
        if ext["mode"] != "ATTRIBUTES":  # indices come back as numbers: write them at the stride
            out = np.asarray(out).astype({2: "<u2", 4: "<u4"}[ext["byteStride"]])
        return np.ascontiguousarray(out).tobytes()

    def _strided(self, view_index: int, offset: int, dtype, width: int, count: int) -> np.ndarray:
        v = self.g.bufferViews[view_index]
        data = self.view(view_index)
        item = np.dtype(dtype).itemsize
        stride = v.byteStride or item * width
        need = offset + (count - 1) * stride + item * width if count else 0
        if need > len(data):
            raise FileFormatError(f"{self.base}: an accessor runs past buffer view {view_index}")
        arr = np.ndarray((count, width), dtype=np.dtype(dtype).newbyteorder("<"), buffer=data,
                         offset=offset, strides=(stride, item))
        return np.array(arr)

    def accessor(self, i: int) -> np.ndarray:
        """Accessor ``i`` as (count, width) float64 (normalised integers scaled), sparse applied."""
        a = self.g.accessors[i]
        if a.componentType not in _COMPONENT or a.type not in _WIDTH:
            raise FileFormatError(f"{self.base}: accessor {i} has component type {a.componentType} / {a.type}")
        dtype, width = _COMPONENT[a.componentType], _WIDTH[a.type]
        if a.bufferView is None:
            raw = np.zeros((a.count, width), dtype)
        else:
            raw = self._strided(a.bufferView, a.byteOffset or 0, dtype, width, a.count)
        if a.sparse is not None and a.sparse.count:
            s = a.sparse
            idx = self._strided(s.indices.bufferView, s.indices.byteOffset or 0,
                                _COMPONENT[s.indices.componentType], 1, s.count)[:, 0].astype(np.int64)
            if idx.size and (idx.min() < 0 or idx.max() >= a.count):
                raise FileFormatError(f"{self.base}: accessor {i}: sparse indices out of range")
            vals = self._strided(s.values.bufferView, s.values.byteOffset or 0, dtype, width, s.count)
            raw = raw.copy()
            raw[idx] = vals
        out = raw.astype(np.float64)
        if a.normalized and np.issubdtype(dtype, np.integer):
            info = np.iinfo(dtype)
            out = out / info.max if info.min == 0 else np.maximum(out / info.max, -1.0)
        return out


def _triangles(indices: np.ndarray, mode: int) -> np.ndarray:
    if mode == 4:
        return indices[: indices.size // 3 * 3].reshape(-1, 3)
    if mode == 5:  # strip: every other triangle reversed to keep the winding
        t = np.stack([indices[:-2], indices[1:-1], indices[2:]], axis=1)
        t[1::2] = t[1::2][:, [1, 0, 2]]
        return t
    if mode == 6:  # fan
        return np.stack([np.full(indices.size - 2, indices[0]), indices[1:-1], indices[2:]], axis=1)
    raise ValueError(mode)


def vertex_normals(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (V, 3), unit length (0 for a vertex on no face).

    Parameters
    ----------
    positions : (V, 3) float
    triangles : (T, 3) int, counter-clockwise faces seen from outside (glTF's front)
    """
    p = np.asarray(positions, np.float64)
    f = np.cross(p[triangles[:, 1]] - p[triangles[:, 0]], p[triangles[:, 2]] - p[triangles[:, 0]])
    n = np.zeros_like(p)
    for k in range(3):
        np.add.at(n, triangles[:, k], f)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def _material(gltf, i: int, dec: _Decoder, warnings: list[str]) -> Material:
    m = gltf.materials[i]
    pbr = m.pbrMetallicRoughness
    colour = np.asarray(pbr.baseColorFactor if pbr and pbr.baseColorFactor else [1, 1, 1, 1], np.float32)
    name = m.name or f"material {i}"
    texture = None
    info = pbr.baseColorTexture if pbr else None
    if info is not None:
        texture = _texture(gltf, info.index, dec, f"{name}", warnings)
    return Material(name, colour, texture, "KHR_materials_unlit" in (m.extensions or {}), bool(m.doubleSided))


def _texture(gltf, index: int, dec: _Decoder, where: str, warnings: list[str]) -> np.ndarray | None:
    import cv2

    tex = gltf.textures[index]
    ext = tex.extensions or {}
    source = tex.source
    if source is None:
        kinds = ", ".join(sorted(ext)) or "no image"
        warnings.append(f"{where}: its base-colour texture is {kinds}, which lipcap cannot decode (PNG and "
                        "JPEG only): drawn in the base colour")
        return None
    img = gltf.images[source]
    try:
        if img.bufferView is not None:
            data = dec.view(img.bufferView)
        elif img.uri and img.uri.startswith("data:"):
            data = base64.b64decode(img.uri.split(",", 1)[1])
        elif img.uri:
            data = (dec.base.parent / unquote(img.uri)).read_bytes()
        else:
            data = b""
    except (OSError, FileFormatError, ValueError) as exc:
        warnings.append(f"{where}: its texture cannot be read ({exc}): drawn in the base colour")
        return None
    pixels = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if pixels is None:
        warnings.append(f"{where}: its texture ({img.mimeType or img.uri or 'no image'}) is not PNG or JPEG: "
                        "drawn in the base colour")
        return None
    if pixels.dtype != np.uint8:
        pixels = (pixels / 257).astype(np.uint8)
    if pixels.ndim == 2:
        pixels = cv2.cvtColor(pixels, cv2.COLOR_GRAY2RGBA)
    elif pixels.shape[2] == 3:
        pixels = cv2.cvtColor(pixels, cv2.COLOR_BGR2RGBA)
    else:
        pixels = cv2.cvtColor(pixels, cv2.COLOR_BGRA2RGBA)
    return np.ascontiguousarray(pixels)


def _texture_transform(uv: np.ndarray, ext: dict) -> np.ndarray:
    """KHR_texture_transform: uv' = T · R · S · uv."""
    sx, sy = ext.get("scale", [1.0, 1.0])
    ox, oy = ext.get("offset", [0.0, 0.0])
    r = float(ext.get("rotation", 0.0))
    c, s = np.cos(r), np.sin(r)
    u, v = uv[:, 0] * sx, uv[:, 1] * sy
    return np.stack([c * u + s * v + ox, -s * u + c * v + oy], axis=1)


def read_gltf(path, max_vertices: int = MAX_VERTICES, max_bytes: int = MAX_FILE_BYTES) -> GltfModel:
    """Read a glTF 2.0 file's default scene into arrays.

    Parameters
    ----------
    path : path-like
        ``.glb`` or ``.gltf`` (external ``.bin`` files and images beside it, or data: URIs).
    max_vertices : int
        Refuse a scene with more vertices than this, over all primitives.
    max_bytes : int
        Refuse a file larger than this without reading it.

    Raises
    ------
    FileFormatError
        Not glTF 2.0, damaged, over a budget, an extension it requires that is not read here
        (e.g. Draco), or meshopt compression without the ``meshopt`` package.
    """
    from pygltflib import GLTF2

    path = Path(path)
    doc, blob = _read_container(path, max_bytes)
    required = set(doc.get("extensionsRequired", [])) - _HANDLED
    if required:
        hint = (" (export without Draco, or compress with meshopt: gltfpack -cc)"
                if "KHR_draco_mesh_compression" in required else "")
        raise FileFormatError(f"{path}: requires {', '.join(sorted(required))}, which lipcap does not read{hint}")
    try:
        with warnings_module.catch_warnings():  # dataclasses-json warns of every absent optional uri
            warnings_module.simplefilter("ignore", RuntimeWarning)
            gltf = GLTF2.from_json(json.dumps(doc))
    except Exception as exc:  # noqa: BLE001 - dataclasses-json raises whatever a bad field causes
        raise FileFormatError(f"{path}: glTF JSON that does not follow the schema ({exc})") from None
    dec = _Decoder(gltf, blob, path)
    warnings: list[str] = []
    try:
        return _read_scene(gltf, doc, dec, path, warnings, max_vertices)
    except (IndexError, KeyError, TypeError, AttributeError, struct.error) as exc:
        raise FileFormatError(f"{path}: damaged glTF (a reference or field is wrong: {exc!r})") from None


def _read_scene(gltf, doc: dict, dec: _Decoder, path: Path, warnings: list[str], max_vertices: int) -> GltfModel:
    scene_index = gltf.scene if gltf.scene is not None else 0
    if gltf.scenes:
        roots = list(gltf.scenes[scene_index].nodes or [])
    else:  # no scene: every node that is no one's child
        children = {c for n in gltf.nodes for c in (n.children or [])}
        roots = [i for i in range(len(gltf.nodes)) if i not in children]
    instances = []  # (node index, mesh index, world matrix)
    stack = [(i, np.eye(4), 0) for i in roots]
    while stack:
        i, parent, depth = stack.pop()
        if depth > 64:
            raise FileFormatError(f"{path}: node hierarchy deeper than 64 (a cycle?)")
        node = gltf.nodes[i]
        world = parent @ _node_matrix(node)
        if node.mesh is not None:
            instances.append((i, node.mesh, world, doc["nodes"][i].get("weights")))  # pygltflib drops it
        stack.extend((c, world, depth + 1) for c in (node.children or []))
    instances.sort(key=lambda t: t[0])  # file order, whatever the traversal
    total = sum(gltf.accessors[p.attributes.POSITION].count for _, m, _, _ in instances
                for p in gltf.meshes[m].primitives if p.attributes.POSITION is not None)
    if total > max_vertices:
        raise FileFormatError(f"{path}: {total} vertices, more than the budget of {max_vertices} (decimate the "
                              "mesh or export the head alone)")
    materials = [_material(gltf, k, dec, warnings) for k in range(len(gltf.materials))]
    default_material = None
    names: list[str] = []
    defaults: dict[str, float] = {}
    prims = []
    for node_i, mesh_i, world, node_weights in instances:
        mesh = gltf.meshes[mesh_i]
        extras = mesh.extras if isinstance(mesh.extras, dict) else {}
        n_targets = max((len(p.targets or []) for p in mesh.primitives), default=0)
        mesh_names = list(extras.get("targetNames") or [])
        if n_targets and len(mesh_names) != n_targets:
            label = mesh.name or f"mesh{mesh_i}"
            warnings.append(f"{label}: {n_targets} morph targets but {len(mesh_names)} target names: "
                            f"named {label}.0 … {label}.{n_targets - 1}")
            mesh_names = [f"{label}.{k}" for k in range(n_targets)]
        weights = node_weights if node_weights is not None else mesh.weights
        for k, nm in enumerate(mesh_names):
            if nm not in names:
                names.append(nm)
                defaults[nm] = float(weights[k]) if weights is not None and k < len(weights) else 0.0
        lin = world[:3, :3]
        normal_m = np.linalg.inv(lin).T if abs(np.linalg.det(lin)) > 1e-300 else lin
        # Unit determinant: normals are renormalised, but normal deltas add to them as they are.
        normal_m = normal_m / abs(np.linalg.det(normal_m)) ** (1 / 3)
        for p_i, prim in enumerate(mesh.primitives):
            label = f"{mesh.name or f'mesh{mesh_i}'}/{p_i} (node {node_i})"
            mode = 4 if prim.mode is None else prim.mode
            if mode not in (4, 5, 6):
                warnings.append(f"{label}: points or lines (mode {mode}) are not drawn")
                continue
            if prim.attributes.POSITION is None:
                warnings.append(f"{label}: no POSITION, skipped")
                continue
            base = dec.accessor(prim.attributes.POSITION)[:, :3]
            v = base.shape[0]
            idx = (dec.accessor(prim.indices)[:, 0].astype(np.int64) if prim.indices is not None
                   else np.arange(v, dtype=np.int64))
            if idx.size and (idx.min() < 0 or idx.max() >= v):
                raise FileFormatError(f"{path}: {label}: triangle indices beyond its {v} vertices")
            tris = _triangles(idx, mode)
            pos = base @ lin.T + world[:3, 3]
            if np.linalg.det(lin) < 0:  # a mirroring transform turns faces inside out
                tris = tris[:, [0, 2, 1]]
            if prim.attributes.NORMAL is not None:
                nrm = dec.accessor(prim.attributes.NORMAL)[:, :3] @ normal_m.T
                ln = np.linalg.norm(nrm, axis=1, keepdims=True)
                nrm = np.divide(nrm, ln, out=np.zeros_like(nrm), where=ln > 0)
            else:
                nrm = vertex_normals(pos, tris)
            mat_i = prim.material
            if mat_i is None:
                if default_material is None:
                    default_material = len(materials)
                    materials.append(Material("default", np.ones(4, np.float32)))
                mat_i = default_material
            uv = None
            tinfo = gltf.materials[prim.material].pbrMetallicRoughness.baseColorTexture \
                if prim.material is not None and gltf.materials[prim.material].pbrMetallicRoughness else None
            if tinfo is not None and materials[mat_i].texture is not None:
                tt = (tinfo.extensions or {}).get("KHR_texture_transform", {})
                channel = tt.get("texCoord", tinfo.texCoord or 0)
                acc = getattr(prim.attributes, f"TEXCOORD_{channel}", None)
                if acc is None:
                    warnings.append(f"{label}: textured, but has no TEXCOORD_{channel}: drawn in the base colour")
                else:
                    uv = dec.accessor(acc)[:, :2]
                    if tt:
                        uv = _texture_transform(uv, tt)
            colours = None
            if prim.attributes.COLOR_0 is not None:
                c = dec.accessor(prim.attributes.COLOR_0)
                colours = np.hstack([c[:, :3], c[:, 3:4] if c.shape[1] == 4 else np.ones((v, 1))])
            m_targets = np.zeros((len(mesh_names), v, 3))
            m_normals = np.zeros((len(mesh_names), v, 3))
            have_normals = np.zeros(len(mesh_names), bool)
            for k, target in enumerate(prim.targets or []):
                if not isinstance(target, dict):  # pygltflib keeps targets as dicts; be lenient
                    target = dict(vars(target))
                if target.get("POSITION") is not None:
                    m_targets[k] = dec.accessor(target["POSITION"])[:, :3] @ lin.T
                if target.get("NORMAL") is not None:
                    m_normals[k] = dec.accessor(target["NORMAL"])[:, :3] @ normal_m.T
                    have_normals[k] = True
            for k in np.nonzero(~have_normals & (np.abs(m_targets).max(axis=(1, 2)) > 0))[0] \
                    if len(mesh_names) else []:
                # No normal deltas in the file: the moved faces' normals, less the rest pose's.
                m_normals[k] = vertex_normals(pos + m_targets[k], tris) - nrm
            arrays = [pos, nrm, m_targets, m_normals] + ([uv] if uv is not None else []) + \
                ([colours] if colours is not None else [])
            if not all(np.isfinite(a).all() for a in arrays):
                raise FileFormatError(f"{path}: {label}: non-finite vertex data")
            prims.append(Primitive(label, pos.astype(np.float32), nrm.astype(np.float32),
                                   None if uv is None else uv.astype(np.float32),
                                   None if colours is None else colours.astype(np.float32),
                                   tris.astype(np.uint32), m_targets.astype(np.float32),
                                   m_normals.astype(np.float32), tuple(mesh_names), mat_i))
    if not prims:
        raise FileFormatError(f"{path}: the scene has no triangle meshes")
    return GltfModel(prims, materials, tuple(names), defaults, warnings)

