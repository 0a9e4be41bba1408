"""``shellnoise impulses SCENE -o FILE.npz``: the generated Gaussians with the scene's camera
and background, in the format of ``mi_shellnoise.gaussian_file`` (its docstring lists the
arrays; the camera convention is docs/SCENES.md's)."""
from __future__ import annotations

import time

import numpy as np

from .. import files, gaussian_file
from ..model.shell import explicit_bytes
from ..scene import load


def configure(p):
    p.add_argument("scene", help="scene TOML file")
    p.add_argument("-o", "--output", required=True, help="output .npz")


def export(sc, path: str) -> tuple[dict, object]:
    """Write the scene's Gaussians to ``path``; return (counts, memory, timings) and them.
    An output that is one of the scene's files (or not a regular file) is refused first."""
    inputs = sc.input_files()
    files.check_outputs([path], inputs)
    t0 = time.perf_counter()
    sn = sc.noise()
    t1 = time.perf_counter()
    gs = sn.gaussians()
    t2 = time.perf_counter()
    gaussian_file.write(path, gs, sc.camera, sc.background, inputs)
    n_imp = len(np.unique(gs.impulse)) if len(gs) else 0
    return {"cells": len(sn), "impulses": n_imp, "gaussians": len(gs),
            "definition_bytes": sn.definition_bytes(), "explicit_bytes": explicit_bytes(len(gs)),
            "cells_seconds": t1 - t0, "impulses_seconds": t2 - t1}, gs


def run(args):
    st, _ = export(load(args.scene), args.output)
    print(f"{args.output}: {st['cells']} cells, {st['impulses']} impulses, {st['gaussians']} "
          f"Gaussians")
    print(f"memory: definition {st['definition_bytes'] / 1e6:.3f} MB (cells + tables) versus "
          f"explicit list {st['explicit_bytes'] / 1e6:.3f} MB (13 float32 per Gaussian), ratio "
          f"{st['explicit_bytes'] / max(st['definition_bytes'], 1):.1f}x")
    print(f"time: cells + fields {st['cells_seconds']:.2f} s, impulses + Gaussians "
          f"{st['impulses_seconds']:.2f} s")
    return 0
