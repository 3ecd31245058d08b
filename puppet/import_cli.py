"""``lipcap character import``: a glTF head with morph targets → a character file; ``lipcap character
fetch``: three.js's Face Cap head, for trying it."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lipcap.errors import ConfigError


def parse_keys(items: list[str]) -> dict[str, str]:
    """``["open=jawOpen:1", "closed="]`` → {"open": "jawOpen:1", "closed": ""} (each key once)."""
    keys: dict[str, str] = {}
    for item in items:
        name, sep, recipe = item.partition("=")
        if not sep or not name.strip():
            raise ConfigError(f"--key {item!r} is not NAME=TARGET:WEIGHT,… (NAME= alone is the rest pose)")
        if name.strip() in keys:
            raise ConfigError(f"--key {name.strip()} is given twice")
        keys[name.strip()] = recipe.strip()
    return keys


def main_import(args: argparse.Namespace) -> int:
    from .morph_character import import_gltf

    character = import_gltf(args.input, parse_keys(args.key), name=args.name, max_vertices=args.max_vertices)
    for w in character.meta.get("warnings", []):
        print(f"warning: {w}", file=sys.stderr)
    # Everything is checked and built before the file is written: a refused import writes nothing.
    character.save(args.out)
    g = character.geometry
    ratios = ", ".join(f"{100 * r:.2f} %" for r in character.explained_variance_ratio)
    print(f"{character.name}: {len(g.parts)} parts, {g.n_vertices} vertices, {g.triangles.shape[0]} triangles, "
          f"{len(character.target_names)} morph targets; key PCA over the recipes: "
          f"{character.n_components} components explain {ratios}; identity {character.identity()}")
    if "credit" in character.meta:
        print(character.meta["credit"])
    print(f"wrote {Path(args.out)}", file=sys.stderr)
    return 0


def main_fetch(args: argparse.Namespace) -> int:
    from .facecap import CREDIT, KEYS, fetch_facecap

    path = fetch_facecap()
    keys = " ".join(f"--key {k}={v}" for k, v in KEYS.items())
    print(f"{path}\n{CREDIT}\nimport it with: lipcap character import {path} {keys} --out facecap.npz")
    return 0
