"""``lipcap render``: offline animation from JSON lines (as the paper made its animation),
and ``lipcap character show``: the character's key shapes as a picture."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from lipcap.errors import ConfigError, FileFormatError
from lipcap.link.codec import FLAG_FOUND, STATUS, STATUS_NO_LIPS, Message, coeffs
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


def key_sheet(character: Character, size: tuple[int, int] = (320, 280)) -> np.ndarray:
    """The character's key shapes side by side, labelled (BGR)."""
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
    return np.hstack(tiles)


def main_show(args: argparse.Namespace) -> int:
    character = Character.load(args.character or default_character_path())
    with atomic_file(args.out) as tmp:
        if not cv2.imwrite(str(tmp), key_sheet(character)):
            raise FileFormatError(f"cannot write {args.out} (a .png or .jpg name?)")
    ratios = ", ".join(f"{100 * r:.2f} %" for r in character.explained_variance_ratio)
    print(f"{character.name}: {character.n_vertices} vertices, key shapes {', '.join(character.key_names)}; "
          f"components explain {ratios}")
    return 0
