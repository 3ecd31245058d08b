"""``lipcap render``: offline animation from JSON lines (as the paper made its animation),
and ``lipcap character show``: the character's key shapes as a picture."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
from lipcap.link.codec import FLAG_FOUND, STATUS, STATUS_NO_LIPS, Message, coeffs
from tqdm import tqdm

from lipcap.errors import ConfigError, FileFormatError
from lipcap.jsonlines import read_pose_lines
from lipcap.outputs import atomic_file

from .character import Character, default_character_path
from .gl import Offscreen, headless_context
from .output import FrameSink, draw_status, parse_size
from .pose import PoseFollower
from .scene import PuppetScene


def _line_time(line: dict, k: int, fps: float) -> float:
    if "timestamp_us" in line:
        return float(line["timestamp_us"]) / 1e6
    if "timestamp" in line:  # lipcap run --out, lipcap extract: seconds
        return float(line["timestamp"])
    return k / fps


def _as_message(line: dict, k: int, where: str) -> Message:
    if not line.get("found", True):
        return Message(STATUS, k % 65536, 0, 0, status=STATUS_NO_LIPS)
    vec = line.get("character")
    if vec is None:
        raise FileFormatError(f"{where}: no \"character\" coefficients "
                              "(run lipcap calibrate mapping and lipcap run, or the demo)")
    return coeffs(k % 65536, 0, vec, (), FLAG_FOUND)


def main_render(args: argparse.Namespace) -> int:
    path = Path(args.input)
    # HELLO lines of a decoded capture (lipcap link decode) carry no pose.
    numbered = [(k, ln) for k, ln in read_pose_lines(path, "to render") if ln.get("type") != "HELLO"]
    if not numbered:
        raise FileFormatError(f"{path}: no pose lines to render")
    lines, line_no = [ln for _, ln in numbered], [k for k, _ in numbered]
    character = Character.load(args.character or default_character_path())
    size = parse_size(args.size)
    times = [_line_time(ln, k, args.fps) for k, ln in enumerate(lines)]
    back = next((k for k in range(1, len(times)) if times[k] < times[k - 1]), None)
    if back is not None:
        raise FileFormatError(f"{path}:{line_no[back]}: timestamp {times[back]:g} s is before the line "
                              f"above it ({times[back - 1]:g} s): timestamps must not decrease")
    t0 = times[0]
    n_frames = int(np.floor((times[-1] - t0) * args.fps + 1e-9)) + 1
    if n_frames > args.max_frames:
        raise ConfigError(f"the lines span {times[-1] - t0:g} s: {n_frames} frames at {args.fps:g} fps, more "
                          f"than --max-frames {args.max_frames}; raise it if that is meant (nothing was written)")
    ctx = headless_context()
    scene = PuppetScene(ctx, character)
    target = Offscreen(ctx, size)
    follower = PoseFollower(character)
    sink = FrameSink(args.out, args.fps, size)
    nxt = 0
    try:
        for f in tqdm(range(n_frames), unit="frame", file=sys.stderr, desc="render", disable=None):
            now = f / args.fps
            # Frame-accurate: every line whose timestamp has come is applied before this frame.
            while nxt < len(lines) and times[nxt] - t0 <= now + 1e-9:
                follower.message(_as_message(lines[nxt], nxt, f"{path}:{line_no[nxt]}"), times[nxt] - t0)
                nxt += 1
            pose = follower.update(now)
            target.use()
            scene.draw(pose, size)
            sink.write(cv2.cvtColor(target.read(), cv2.COLOR_RGB2BGR) if args.no_status else
                       draw_status(target.read(), f"frame {f}  {follower.status.state}"))
        if ctx.error != "GL_NO_ERROR":
            raise FileFormatError(f"OpenGL error while rendering: {ctx.error}")
    except BaseException:
        sink.abort()  # an earlier video at --out stays as it was
        raise
    sink.close()
    print(f"rendered {sink.count} frames from {len(lines)} lines → {args.out}", file=sys.stderr)
    return 0


def key_sheet(character, size: tuple[int, int] = (320, 280), credit: str | None = None) -> np.ndarray:
    """The character's key shapes side by side, labelled (BGR); ``credit`` along the bottom."""
    ctx = headless_context()
    scene = PuppetScene(ctx, character)
    target = Offscreen(ctx, size)
    tiles = []
    for name in character.key_names:
        target.use()
        scene.draw(character.key_coefficients(name), size)
        tile = cv2.cvtColor(target.read(), cv2.COLOR_RGB2BGR)
        cv2.putText(tile, name, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (40, 40, 40), 2, cv2.LINE_AA)
        tiles.append(tile)
    scene.release()
    target.release()
    sheet = np.hstack(tiles)
    if credit:
        cv2.putText(sheet, credit, (10, size[1] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (60, 60, 60), 1, cv2.LINE_AA)
    return sheet


def describe(character) -> str:
    """What ``lipcap character show`` prints: key shapes (recipes for a morph character) and their PCA."""
    ratios = ", ".join(f"{100 * r:.2f} %" for r in character.explained_variance_ratio)
    lines = []
    if hasattr(character, "recipes"):
        g = character.geometry
        m = character.meta
        lines.append(f"{character.name}: imported from {m.get('source')} (sha256 {str(m.get('source_sha256'))[:16]}…), "
                     f"{len(g.parts)} parts, {g.n_vertices} vertices, {g.triangles.shape[0]} triangles, "
                     f"{len(g.textures)} textures; identity {character.identity()}")
        lines.append(f"  morph targets ({len(character.target_names)}): {', '.join(character.target_names)}")
        lo, hi = character.weight_range
        lines.append(f"  key recipes (morph weights; weights from α_cg are clipped to [{lo:g}, {hi:g}]):")
        for name, rec in zip(character.key_names, character.recipes):
            used = ", ".join(f"{t}:{w:g}" for t, w in zip(character.target_names, rec) if w) or "(rest pose)"
            lines.append(f"    {name:<9} {used}")
        defaults = m.get("file_default_weights") or {}
        if defaults:
            lines.append(f"  the file's default weights ({len(defaults)} non-zero) are not the rest pose here")
        for w in m.get("warnings", []):
            lines.append(f"  warning: {w}")
    else:
        lines.append(f"{character.name}: {character.n_vertices} vertices, {character.triangles.shape[0]} "
                     f"triangles (2-D, its key shapes as vertex positions); identity {character.identity()}")
    lines.append(f"  key PCA: {character.n_components} components explain {ratios}")
    lines.append(f"  {'key':<9} α_cg (SD)")
    for name in character.key_names:
        lines.append(f"    {name:<9} {np.round(character.key_coefficients(name), 3).tolist()}"
                     + ("   (neutral)" if name == character.neutral else ""))
    if hasattr(character, "recipes"):
        for i, comp in enumerate(character.components):
            top = np.argsort(-np.abs(comp))[:4]
            lines.append(f"  e{i + 1} (SD {character.std[i]:.3f} in weight): " + ", ".join(
                f"{character.target_names[j]} {comp[j]:+.3f}" for j in top if abs(comp[j]) > 1e-9))
    if character.meta.get("credit"):
        lines.append(f"  {character.meta['credit']}")
    return "\n".join(lines)


def main_show(args: argparse.Namespace) -> int:
    character = Character.load(args.file or args.character or default_character_path())
    print(describe(character))
    if args.out:
        with atomic_file(args.out) as tmp:
            if not cv2.imwrite(str(tmp), key_sheet(character, credit=character.meta.get("credit"))):
                raise FileFormatError(f"cannot write {args.out} (a .png or .jpg name?)")
        print(f"wrote {args.out}", file=sys.stderr)
    return 0
