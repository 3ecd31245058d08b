import ast
from pathlib import Path

import numpy as np
import pytest

from lipcap.errors import FileFormatError
from lipcap.puppet.character import KEY_NAMES, Character, default_character_path
from lipcap.puppet.dog import build_dog


@pytest.fixture(scope="module")
def dog():
    return Character.load(default_character_path())


def test_bundled_file_is_what_the_code_generates(dog):
    """The bundled file and a rebuild on this machine agree, and so do their identities (HELLO's
    character id): the rebuild's last bits differ between numpy/BLAS builds and CPUs."""
    built = build_dog()
    np.testing.assert_array_equal(dog.triangles, built.triangles)
    # Key shapes are built from sin/cos and sums: a few ulps (1e-16 units) between machines.
    np.testing.assert_allclose(dog.keys, built.keys, rtol=0, atol=1e-12)
    # The PCA of four shapes is well conditioned (singular values far apart): 1e-12 is ~1e4 ulps.
    np.testing.assert_allclose(dog.coefficients, built.coefficients, rtol=0, atol=1e-12)
    assert dog.identity() == built.identity()


def _gesvd(a, full_matrices=True):
    """numpy.linalg.svd's signature over LAPACK's other SVD driver (gesvd, not gesdd)."""
    import scipy.linalg

    return scipy.linalg.svd(a, full_matrices=full_matrices, lapack_driver="gesvd")


def test_identity_does_not_depend_on_float_bits(dog, monkeypatch):
    """One ulp on every key coordinate, or the PCA from another LAPACK driver, is the same
    character; a moved vertex, another triangle or another neutral key is not."""
    def rebuilt(keys=dog.keys, triangles=dog.triangles, neutral=dog.neutral):
        return Character.from_keys(dog.name, triangles, dog.colours, dog.key_names, keys, neutral)

    assert rebuilt().identity() == dog.identity()
    assert rebuilt(np.nextafter(dog.keys, np.inf)).identity() == dog.identity()
    assert rebuilt(np.nextafter(dog.keys, -np.inf)).identity() == dog.identity()
    import lipcap.pca

    monkeypatch.setattr(lipcap.pca.np.linalg, "svd", _gesvd)
    other = rebuilt()
    monkeypatch.undo()
    assert other.identity() == dog.identity()
    # The sign convention holds across drivers too (ties between mirrored vertices included).
    np.testing.assert_allclose(other.components, dog.components, rtol=0, atol=1e-10)
    moved = dog.keys.copy()
    moved[0, 0, 0] += 1e-4
    assert rebuilt(moved).identity() != dog.identity()
    assert rebuilt(triangles=dog.triangles[::-1]).identity() != dog.identity()
    assert rebuilt(neutral="open").identity() != dog.identity()


def test_four_key_shapes_and_their_pca(dog):
    assert dog.key_names == KEY_NAMES and dog.neutral == "closed"
    assert dog.n_components == 3  # four shapes span three directions
    # Jaw opening dominates, as for the paper's dog (91.9 %).
    assert dog.explained_variance_ratio[0] > 0.85
    # Coefficients are in standard deviations over the key shapes.
    np.testing.assert_allclose(dog.coefficients.std(axis=1, ddof=1), 1.0, rtol=1e-9)
    for j, name in enumerate(dog.key_names):
        np.testing.assert_allclose(dog.shape(dog.coefficients[:, j]), dog.keys[j], atol=1e-9)
    # The first component separates "open" from the three near-closed shapes
    # (2.0 would be the most four values with one SD allow).
    a1 = dog.coefficients[0]
    assert np.argmax(np.abs(a1)) == 0 and abs(a1[0] - a1[1:].mean()) > 1.5


def test_open_mouth_drops_the_jaw(dog):
    closed = dog.shape(dog.key_coefficients("closed"))
    opened = dog.shape(dog.key_coefficients("open"))
    moved = np.linalg.norm(opened - closed, axis=1)
    assert moved.max() > 0.2 and (moved < 1e-9).mean() > 0.5  # eyes, ears, head stay put
    assert dog.offsets().shape == (3, dog.n_vertices, 2)


def test_display_side_does_not_import_vision_code():
    for path in Path(default_character_path()).parents[1].glob("*.py"):
        tree = ast.parse(path.read_text())
        names = [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        names += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        assert not [m for m in names if "host" in m or "calibration" in m], path


def test_bad_files(tmp_path):
    with pytest.raises(FileFormatError, match="not found"):
        Character.load(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04junk")
    with pytest.raises(FileFormatError, match="not a readable"):
        Character.load(tmp_path / "junk.npz")


@pytest.mark.parametrize("damage,message", [
    (lambda a: a["keys"].__setitem__((0, 0, 0), np.nan), "non-finite values in keys"),
    (lambda a: a["mean"].__setitem__(3, np.inf), "non-finite values in mean"),
    (lambda a: a["triangles"].__setitem__((0, 0), -1), "negative vertex indices"),
    (lambda a: a["std"].__setitem__(0, 0.0), "zero or negative deviation"),
])
def test_a_damaged_character_is_refused(dog, tmp_path, damage, message):
    """NaN vertices, a negative triangle index or a zero SD would draw garbage: refused on load."""
    import json

    with np.load(default_character_path()) as z:
        arrays = {k: np.array(z[k]) for k in z.files}
    damage(arrays)
    path = tmp_path / "damaged.npz"
    np.savez(path, **arrays)
    assert json.loads(bytes(arrays["header"]).decode())["format"] == "lipcap.character"
    with pytest.raises(FileFormatError, match=message):
        Character.load(path)


def test_the_identity_is_what_docs_protocol_md_says(dog):
    """A display written elsewhere computes HELLO's character id from the recipe in the protocol
    document; this does it with hashlib alone, without lipcap's code."""
    import hashlib
    import json

    h = hashlib.sha256(b"lipcap.character/2\0")
    for name in ("key_names", "keys", "neutral", "triangles"):
        h.update(name.encode() + b"\0")
        if name in ("keys", "triangles"):
            arr = np.rint(dog.keys * 2.0**20) if name == "keys" else dog.triangles
            h.update(json.dumps(list(arr.shape), separators=(",", ":")).encode() + b"\0")
            h.update(arr.astype("<i8").tobytes())
        else:
            value = list(dog.key_names) if name == "key_names" else dog.neutral
            h.update(json.dumps(value, separators=(",", ":")).encode() + b"\0")
    assert h.hexdigest()[:16] == dog.identity()
