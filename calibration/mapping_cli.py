"""``lipcap calibrate mapping``: key frames of the speaker ↔ key shapes of the character."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from lipcap.errors import ConfigError, DatasetError
from lipcap.host.calib import LipCalibration
from lipcap.host.extract import Extractor
from lipcap.host.frame_source import iter_frames, read_image
from lipcap.host.shape_model import LipShapeModel
from lipcap.puppet.character import Character, default_character_path
from lipcap.typedconfig import from_dict

from .mapping import PAPER_X, fit_mapping, key_frame_coefficients


def parse_keys(text: str) -> list[tuple[str, str]]:
    """``open=a.png,closed=12,open=b.png`` → [(key, frame), …] (a key may repeat)."""
    pairs = []
    for item in text.split(","):
        if "=" not in item:
            raise ConfigError(f"--keys entry {item!r} is not KEY=FRAME")
        key, frame = item.split("=", 1)
        if not key or not frame:
            raise ConfigError(f"--keys entry {item!r} is not KEY=FRAME")
        pairs.append((key.strip(), frame.strip()))
    return pairs


def parse_x(text: str) -> np.ndarray:
    """``paper`` or rows separated by ``;`` of comma-separated 0/1/-1."""
    if text == "paper":
        return PAPER_X.copy()
    try:
        x = np.array([[float(v) for v in row.split(",")] for row in text.split(";")])
    except ValueError:
        raise ConfigError(f"--x {text!r}: expected 'paper' or rows like '-1,0,0;0,-1,0'") from None
    bad = sorted({float(v) for v in x.ravel() if v not in (-1.0, 0.0, 1.0)})
    if bad:
        raise ConfigError(f"--x {text!r}: entries are -1, 0 or 1 (a character component follows a lip "
                          f"component, its mirror, or not at all), got {bad}")
    return x


def _key_images(pairs, recording):
    wanted = {}
    images = {}
    for key, frame in pairs:
        if recording is not None and frame.isdigit():
            wanted.setdefault(int(frame), []).append(key)
        else:
            images[(key, frame)] = read_image(frame)
    if wanted:
        for f in iter_frames(recording):
            if f.index in wanted and f.image is not None:
                for key in wanted[f.index]:
                    images[(key, str(f.index))] = f.image
        missing = sorted(i for i in wanted if not any((k, str(i)) in images for k in wanted[i]))
        if missing:
            raise DatasetError(f"{recording}: frame(s) {missing} not found or unreadable")
    return [(key, frame, images[(key, frame)]) for key, frame in pairs]


def main_mapping(args: argparse.Namespace) -> int:
    model = LipShapeModel.load(args.lip_model)
    if "calibration" not in model.meta:
        raise ConfigError(f"{args.lip_model} does not record its threshold calibration")
    calib = from_dict(LipCalibration, model.meta["calibration"])
    character = Character.load(args.character or default_character_path())
    n_cg = args.character_components or min(2, character.n_components)
    if not 1 <= n_cg <= character.n_components:
        raise ConfigError(f"--character-components must be 1 … {character.n_components}")
    extractor = Extractor(calib, n_points=model.n_points)
    a_lip, s = key_frame_coefficients(extractor, model, _key_images(parse_keys(args.keys), args.recording),
                                      character.key_names)
    a_cg = character.coefficients[:n_cg]
    x = parse_x(args.x) if args.x else None
    mapping = fit_mapping(a_lip, s, a_cg, x, meta={
        "lip_model": model.identity(), "character": character.identity(),
        "character_name": character.name, "key_names": list(character.key_names),
        "key_frames": [f"{k}={f}" for k, f in parse_keys(args.keys)]})
    if mapping.meta["regularised"]:
        print(f"warning: A Aᵀ is ill-conditioned (condition {mapping.meta['condition']}); used a "
              f"ridge-regularised least-squares fit, λ = {mapping.meta['ridge_lambda']:.3g}. The key "
              "frames may be too similar: pick frames that differ more.", file=sys.stderr)
    mapped = mapping.e_map @ (mapping.x @ (a_lip @ s))
    print(f"X = {mapping.x.tolist()}   E_map = {np.round(mapping.e_map, 4).tolist()}")
    print(f"{'key':<10}{'character α_cg':>28}{'mapped':>28}{'residual':>10}")
    for j, name in enumerate(character.key_names):
        print(f"{name:<10}{str(np.round(a_cg[:, j], 3).tolist()):>28}"
              f"{str(np.round(mapped[:, j], 3).tolist()):>28}{mapping.meta['residual'][j]:>10.3f}")
    mapping.save(args.out)
    print(f"wrote {Path(args.out)}", file=sys.stderr)
    return 0
