"""The glTF 2.0 reader (puppet/gltf.py): on a GLB the test builds, and on the fetched Face Cap head."""
import json
import struct
import sys

import numpy as np
import pytest
from gltf_build import SPARSE, build, expected, write_glb
from lipcap.puppet.facecap import CREDIT, cached_facecap
from lipcap.puppet.gltf import read_gltf, vertex_normals

from lipcap.errors import FileFormatError

FACECAP = cached_facecap()
needs_facecap = pytest.mark.skipif(
    FACECAP is None, reason="Face Cap not cached: run 'lipcap character fetch' once (tests never download)")


@pytest.fixture(scope="module")
def glb(tmp_path_factory):
    return build(tmp_path_factory.mktemp("gltf") / "test.glb")


def test_meshes_targets_sparse_and_node_transforms(glb):
    m = read_gltf(glb)
    e = expected()
    assert m.target_names == ("jawOpen", "smile", "wide") and m.warnings == []
    assert m.default_weights == {"jawOpen": 0.5, "smile": 0.0, "wide": 0.0}  # the file's, kept apart
    head, eye = m.primitives
    np.testing.assert_allclose(head.positions, e["head_positions"], atol=1e-6)
    np.testing.assert_array_equal(head.indices, e["head_triangles"])
    np.testing.assert_allclose(head.targets, e["head_targets"], atol=1e-6)
    # The sparse target moves exactly its listed vertices.
    moved = np.nonzero(np.abs(head.targets[1]).max(axis=1) > 0)[0]
    np.testing.assert_array_equal(moved, SPARSE)
    # int16 positions (KHR_mesh_quantization) scaled and moved by the node's transform.
    np.testing.assert_allclose(eye.positions, e["eye_positions"], atol=1e-6)
    assert eye.targets.shape == (0, 8, 3) and eye.target_names == ()
    # Normalised uint16 texture coordinates: 1/65535 steps.
    np.testing.assert_allclose(head.uv, e["head_uv"], atol=1.0 / 65535)
    # Normals from the faces (the file has none): a unit sphere's point outward.
    inside = np.abs(head.positions[:, 1]) < 0.99  # the poles' duplicated vertices have odd fans
    cos = np.sum(head.normals[inside] * head.positions[inside], axis=1)
    assert cos.min() > 0.97
    assert all(p.positions.dtype == np.float32 and np.isfinite(p.positions).all() for p in m.primitives)


def test_materials_colour_and_png_texture(glb):
    m = read_gltf(glb)
    skin, red = m.materials
    np.testing.assert_array_equal(skin.texture[..., :3], expected()["checker"])
    assert skin.texture.shape == (8, 8, 4) and (skin.texture[..., 3] == 255).all()
    np.testing.assert_allclose(red.base_colour, [0.8, 0.1, 0.1, 1.0], atol=1e-6)
    assert red.texture is None
    assert [p.material for p in m.primitives] == [0, 1]


def test_normal_deltas_estimated_where_the_file_has_none(glb):
    m = read_gltf(glb)
    head = m.primitives[0]
    wide = head.positions + head.targets[2]
    want = vertex_normals(wide, head.indices.astype(np.int64)) - head.normals
    np.testing.assert_allclose(head.target_normals[2], want, atol=1e-5)


def test_a_basisu_texture_falls_back_to_the_base_colour_with_a_warning(tmp_path):
    m = read_gltf(build(tmp_path / "b.glb", texture="basisu"))
    assert m.materials[0].texture is None and m.primitives[0].uv is None
    assert len(m.warnings) == 1 and "KHR_texture_basisu" in m.warnings[0] and "base colour" in m.warnings[0]


def test_meshopt_compressed_views_decode_to_the_same_arrays(glb, tmp_path):
    pytest.importorskip("meshopt")
    plain, packed = read_gltf(glb), read_gltf(build(tmp_path / "m.glb", meshopt=True))
    for a, b in zip(plain.primitives, packed.primitives):
        np.testing.assert_allclose(a.positions, b.positions, atol=1e-7)
        np.testing.assert_array_equal(a.indices, b.indices)


def test_meshopt_without_the_package_is_a_clear_error(tmp_path, monkeypatch):
    pytest.importorskip("meshopt")
    path = build(tmp_path / "m.glb", meshopt=True)
    monkeypatch.setitem(sys.modules, "meshopt", None)  # import meshopt raises ImportError
    with pytest.raises(FileFormatError, match="EXT_meshopt_compression; install the meshopt package"):
        read_gltf(path)


def test_gltf_json_with_a_data_uri_buffer(glb, tmp_path):
    import base64

    data = glb.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    blob = data[20 + n + 8:]
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    path = tmp_path / "t.gltf"
    path.write_text(json.dumps(doc))
    a, b = read_gltf(glb), read_gltf(path)
    np.testing.assert_array_equal(a.primitives[0].targets, b.primitives[0].targets)


@pytest.mark.parametrize("content,message", [
    (b"solid cube\nfacet normal 0 0 1\n", "not a glTF file"),
    (b"glTF\x02\x00\x00\x00\xff\xff\x00\x00", "truncated"),
    (b'{"asset": {"version": "1.0"}}', "not a glTF 2.0 file"),
    (b"", "not a glTF file"),
])
def test_not_gltf_is_refused(tmp_path, content, message):
    path = tmp_path / "x.glb"
    path.write_bytes(content)
    with pytest.raises(FileFormatError, match=message):
        read_gltf(path)


def test_missing_file_and_a_folder(tmp_path):
    with pytest.raises(FileFormatError, match="not found"):
        read_gltf(tmp_path / "none.glb")
    with pytest.raises(FileFormatError, match="folder"):
        read_gltf(tmp_path)


def test_a_2_gb_file_is_refused_unread(tmp_path):
    path = tmp_path / "huge.glb"
    with open(path, "wb") as f:
        f.write(b"glTF")
        f.truncate(2 * 2**30)  # sparse: no disk used, and the reader must not read it
    with pytest.raises(FileFormatError, match="2048 MiB is larger than"):
        read_gltf(path)


def test_vertex_budget(glb):
    with pytest.raises(FileFormatError, match="195 vertices, more than the budget of 100"):
        read_gltf(glb, max_vertices=100)


def test_required_draco_is_refused_with_a_hint(glb, tmp_path):
    data = glb.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    doc["extensionsRequired"] = ["KHR_draco_mesh_compression"]
    path = tmp_path / "draco.glb"
    write_glb(path, json.dumps(doc), data[20 + n + 8:])
    with pytest.raises(FileFormatError, match="KHR_draco_mesh_compression.*without Draco"):
        read_gltf(path)


def test_out_of_range_indices_are_refused(glb, tmp_path):
    data = glb.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    doc["accessors"][doc["meshes"][0]["primitives"][0]["indices"]]["count"] += 3  # read past the view
    path = tmp_path / "bad.glb"
    write_glb(path, json.dumps(doc), data[20 + n + 8:])
    with pytest.raises(FileFormatError, match="runs past"):
        read_gltf(path)


@needs_facecap
def test_face_cap_head():
    """The real head: meshopt, uint16 positions, int8 normals, int16 morph deltas, basisu texture."""
    m = read_gltf(FACECAP)
    assert len(m.target_names) == 52 and {"jawOpen", "mouthClose", "mouthFunnel", "mouthStretch_L"} <= set(
        m.target_names)
    assert len(m.primitives) == 4 and m.n_vertices == 4368
    head = max(m.primitives, key=lambda p: p.targets.shape[0])
    assert head.positions.shape == (2694, 3) and head.targets.shape == (52, 2694, 3)
    assert any("KHR_texture_basisu" in w for w in m.warnings)
    assert sum(v != 0 for v in m.default_weights.values()) > 10  # the file's defaults are not the rest pose
    # jawOpen moves the chin down (glTF +Y up) by a good part of the head's height.
    jaw = head.targets[m.target_names.index("jawOpen")]
    height = np.ptp(head.positions[:, 1])
    assert jaw[:, 1].min() < -0.1 * height and jaw[:, 1].max() < 0.02 * height
    # The face looks along +Z: most normals of the front half point forward.
    front = head.positions[:, 2] > np.percentile(head.positions[:, 2], 80)
    assert (head.normals[front, 2] > 0).mean() > 0.8
    lengths = np.linalg.norm(head.normals, axis=1)
    np.testing.assert_allclose(lengths, 1.0, atol=1e-3)
    assert CREDIT == "Face Cap model by Bannaflak, via three.js"
