"""What the renderer draws, whatever the character: meshes with morph targets, and their materials.

Both kinds of character turn into a :class:`RenderModel` — the bundled 2-D dog (its PCA offsets are
its morph targets, the coefficients α_cg their weights) and an imported glTF head (its own morph
targets, weights = mean + Σ α_i e_i of the key recipes' PCA) — so the display has one path: the
vertex shader adds ``Σ_j w_j · delta_j`` to each vertex. Pure numpy; no GL here.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RenderPart:
    """A range of triangles drawn with one material.

    ``first``/``count`` index :attr:`RenderModel.triangles`; ``base_colour`` (4,) RGBA;
    ``texture`` index into :attr:`RenderModel.textures` or -1; ``unlit``: colours as given (the
    dog's flat 2-D style), else lit (Blinn-Phong).
    """

    first: int
    count: int
    base_colour: tuple[float, float, float, float]
    texture: int = -1
    unlit: bool = False


@dataclass(frozen=True)
class RenderModel:
    """Arrays of one character for the GPU, all primitives concatenated.

    Attributes
    ----------
    positions, normals : (V, 3) float32
        Rest pose (all weights 0), character/world units, +Y up, +Z towards the viewer.
    uv : (V, 2) float32
        Texture coordinates ((0, 0) = the image's top-left), 0 where untextured.
    colours : (V, 4) float32
        Vertex colours (RGBA, multiplied with the part's base colour); 1 where the file has none.
    triangles : (T, 3) int32
        Indices into the vertex arrays.
    targets, target_normals : (M, V, 3) float32
        Morph deltas of positions and normals per weight.
    parts : list of RenderPart
        Drawn in order; a 2-D character relies on it (painter's order at equal depth).
    textures : list of (H, W, 4) uint8
    frame_lo, frame_hi : (3,) float
        The box the camera frames (the head, over every key shape).
    """

    positions: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    colours: np.ndarray
    triangles: np.ndarray
    targets: np.ndarray
    target_normals: np.ndarray
    parts: list[RenderPart]
    textures: list[np.ndarray]
    frame_lo: np.ndarray
    frame_hi: np.ndarray

    @property
    def n_vertices(self) -> int:
        return self.positions.shape[0]

    @property
    def n_targets(self) -> int:
        return self.targets.shape[0]

    def blend(self, weights: np.ndarray) -> np.ndarray:
        """Vertex positions (V, 3) for morph ``weights`` (M,): what the vertex shader computes."""
        w = np.asarray(weights, np.float64)
        return self.positions + np.tensordot(w, self.targets.astype(np.float64), axes=1)
