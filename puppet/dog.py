"""The default puppet: a friendly 2-D dog, made by code (as the paper's dog, section 3.1).

Parts, drawn in this order (later parts cover earlier ones): ears, head,
eyes, muzzle, mouth interior, tongue, lower jaw, nose, mouth line. Each part
is a small triangle mesh; the four key shapes move the mouth, the jaw, the
tongue and the cheeks:

- ``open``: the jaw drops, the upper lip lifts a little;
- ``closed``: the rest pose, lips together;
- ``clenched``: lips pressed, jaw up a hair, corners pulled out, cheeks up;
- ``e``: mouth wide and slightly open, corners up (vowel /e/).

Run ``python -m lipcap.puppet.dog OUT.npz`` to regenerate the bundled file
(``puppet/characters/dog.npz``); a test checks the two agree.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np

from .character import KEY_NAMES, Character

TAN = (0.80, 0.58, 0.36)
DARK = (0.45, 0.28, 0.16)
CREAM = (0.97, 0.90, 0.78)
BLACK = (0.10, 0.07, 0.07)
WHITE = (0.98, 0.98, 0.98)
MOUTH = (0.36, 0.05, 0.09)
TONGUE = (0.92, 0.45, 0.52)

MOUTH_Y = -0.36  # centre of the mouth line, rest pose
MOUTH_HALF = 0.24  # half-width of the mouth, rest pose
MUZZLE_C, MUZZLE_R = (0.0, -0.26), (0.40, 0.27)
COLS = 25  # samples across the mouth


@dataclass(frozen=True)
class Pose:
    """What a key shape does to the mouth (character units)."""

    jaw: float = 0.0  # jaw drop at the centre
    width: float = 1.0  # mouth width factor
    corners: float = 0.05  # corner lift above the centre of the mouth line
    upper: float = 0.0  # upper lip lift at the centre
    cheeks: float = 0.0  # cheek lift at the muzzle's sides


POSES = {
    "open": Pose(jaw=0.24, width=0.92, corners=0.04, upper=0.025),
    "closed": Pose(),
    "clenched": Pose(jaw=-0.015, width=1.10, corners=0.02, cheeks=0.03),
    "e": Pose(jaw=0.07, width=1.18, corners=0.08, upper=0.015, cheeks=0.02),
}


class _Mesh:
    def __init__(self) -> None:
        self.parts: list[tuple[str, np.ndarray, np.ndarray, tuple[float, float, float]]] = []

    def add(self, name: str, vertices: np.ndarray, triangles: np.ndarray, colour) -> None:
        self.parts.append((name, np.asarray(vertices, float), np.asarray(triangles, int), colour))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        verts, tris, cols = [], [], []
        base = 0
        for _, v, t, c in self.parts:
            verts.append(v)
            tris.append(t + base)
            cols.append(np.tile(c, (len(v), 1)))
            base += len(v)
        return np.vstack(verts), np.vstack(tris), np.vstack(cols)


def _ellipse(c, r, n=40, angle=0.0):
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    x, y = r[0] * np.cos(t), r[1] * np.sin(t)
    ca, sa = math.cos(angle), math.sin(angle)
    ring = np.stack([c[0] + ca * x - sa * y, c[1] + sa * x + ca * y], 1)
    verts = np.vstack([c, ring])
    tris = np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(n)])
    return verts, tris


def _strip(top, bottom):
    """Triangles between two rows of the same length (top row first in the vertex list)."""
    n = len(top)
    verts = np.vstack([top, bottom])
    tris = []
    for i in range(n - 1):
        tris += [[i, i + 1, n + i], [i + 1, n + i + 1, n + i]]
    return verts, np.array(tris)


def _mouth_lines(p: Pose):
    u = np.linspace(-1.0, 1.0, COLS)
    x = u * MOUTH_HALF * p.width
    line = MOUTH_Y + p.corners * u**2
    upper = line + p.upper * (1 - u**2)
    lower = line - p.jaw * np.sqrt(np.clip(1 - u**2, 0, None)) ** 0.8
    return x, upper, lower


def _muzzle_bottom(x):
    return MUZZLE_C[1] - MUZZLE_R[1] * np.sqrt(np.clip(1 - (x / MUZZLE_R[0]) ** 2, 0, None))


def build_pose(p: Pose) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices (V, 2), triangles (T, 3) and colours (V, 3) of the dog in one pose.

    The triangles and colours are the same for every pose; only vertices move.
    """
    m = _Mesh()
    for side in (-1, 1):
        m.add("ear", *_ellipse((0.62 * side, 0.42), (0.21, 0.40), angle=-0.45 * side), DARK)
    m.add("head", *_ellipse((0.0, 0.05), (0.72, 0.66), n=64), TAN)
    for side in (-1, 1):
        m.add("eye", *_ellipse((0.27 * side, 0.22), (0.10, 0.11)), WHITE)
        m.add("pupil", *_ellipse((0.255 * side, 0.205), (0.055, 0.06)), BLACK)
        m.add("glint", *_ellipse((0.235 * side, 0.235), (0.018, 0.018), n=12), WHITE)
    mv, mt = _ellipse(MUZZLE_C, MUZZLE_R, n=64)
    # Cheeks: the muzzle's lower sides rise with the cheek lift.
    side_w = np.clip((np.abs(mv[:, 0]) - 0.15) / 0.25, 0, 1) * (mv[:, 1] < MUZZLE_C[1])
    mv = mv + np.stack([np.zeros(len(mv)), p.cheeks * side_w], 1)
    m.add("muzzle", mv, mt, CREAM)

    x, upper, lower = _mouth_lines(p)
    m.add("mouth", *_strip(np.stack([x, upper], 1), np.stack([x, lower], 1)), MOUTH)
    # Tongue: rows placed between the lips, so it vanishes when the mouth closes.
    rows = []
    for t in (0.0, 0.25, 0.45):
        tx = x * 0.55
        rows.append(np.stack([tx, np.interp(tx, x, lower) + t * (np.interp(tx, x, upper) - np.interp(tx, x, lower))], 1))
    tv = np.vstack(rows)
    tt = []
    for r in range(2):
        for i in range(COLS - 1):
            a, b = r * COLS + i, (r + 1) * COLS + i
            tt += [[a, a + 1, b], [a + 1, b + 1, b]]
    m.add("tongue", tv, np.array(tt), TONGUE)
    # Lower jaw: from the lower lip line down to the chin, dropping with the jaw.
    drop = p.jaw * np.sqrt(np.clip(1 - (x / (MOUTH_HALF * p.width)) ** 2, 0, None)) ** 0.8
    chin = _muzzle_bottom(x * 0.92) - drop - 0.01
    m.add("jaw", *_strip(np.stack([x, lower], 1), np.stack([x * 0.92, chin], 1)), CREAM)
    m.add("nose", *_ellipse((0.0, -0.09), (0.12, 0.075), n=32), BLACK)
    m.add("nose_glint", *_ellipse((-0.035, -0.065), (0.03, 0.015), n=12), (0.5, 0.5, 0.55))
    # Mouth line and philtrum: thin dark strips so a closed mouth still reads.
    m.add("mouth_line", *_strip(np.stack([x, upper + 0.008], 1), np.stack([x, upper - 0.008], 1)), BLACK)
    px = np.array([-0.008, 0.008])
    top_y = -0.16
    m.add("philtrum", *_strip(np.stack([px, [top_y, top_y]], 1),
                             np.stack([px, [upper[COLS // 2], upper[COLS // 2]]], 1)), BLACK)
    return m.arrays()


def build_dog() -> Character:
    """The default character with its four key shapes and their PCA."""
    posed = {k: build_pose(POSES[k]) for k in KEY_NAMES}
    _, tris, cols = posed["closed"]
    keys = np.stack([posed[k][0] for k in KEY_NAMES])
    return Character.from_keys("dog", tris, cols, KEY_NAMES, keys, neutral="closed",
                               meta={"generator": "lipcap.puppet.dog"})


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1 or argv[0] in ("-h", "--help"):
        print("usage: python -m lipcap.puppet.dog OUT.npz  (regenerates the default character)")
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    dog = build_dog()
    dog.save(argv[0])
    ratios = ", ".join(f"{100 * r:.2f} %" for r in dog.explained_variance_ratio)
    print(f"wrote {argv[0]}: {dog.n_vertices} vertices, {len(dog.triangles)} triangles, "
          f"components explain {ratios}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
