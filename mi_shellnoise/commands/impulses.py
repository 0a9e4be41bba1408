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
    p.add_argument("scene", help="scene TOML file, or a packaged scene's name")
    p.add_argument("-o", "--output", default=None, help="output .npz (needed unless --estimate)")
    p.add_argument("--estimate", action="store_true",
                   help="print what the shell would hold (cells, impulses, Gaussians, the bytes "
                   "of them explicit) against the memory budget, and exit without building "
                   "anything")


# bytes a Gaussian takes in the Mitsuba renderers' records and lists (measured on the fur
# bunny: 76 B of record, 7.6 list entries of 4 B)
RENDER_BYTES_PER_GAUSSIAN = 106


def estimate_lines(sc) -> list[str]:
    """The ``--estimate`` report of a scene (``resources.estimate``: upper bounds at full
    density, from the mesh and the parameters alone)."""
    from .. import resources
    if sc.explicit:
        gs = sc.explicit_gaussians()
        n, cells, imp = len(gs), 0, len(np.unique(gs.impulse)) if len(gs) else 0
    else:
        mesh, params = sc.load_mesh(), sc.params()
        est = resources.estimate(mesh, params, len(sc.kernel()))
        cells, imp, n = est["cells"][0], est["impulses"][0], est["gaussians"][0]
    b, how = resources.budget(getattr(sc, "settings", None))
    ex, rend = explicit_bytes(int(n)), int(n) * RENDER_BYTES_PER_GAUSSIAN
    return [f"{sc.path}: at most {cells:.3g} cells, {imp:.3g} impulses, {n:.3g} Gaussians",
            f"explicit: {resources.fmt(ex)} as a list (13 float32 a Gaussian), about "
            f"{resources.fmt(rend)} as renderer records and lists",
            f"memory budget: {resources.fmt(b)} ({how}): the explicit Gaussians "
            + ("fit" if rend <= b else f"are {rend / max(b, 1):.1f}x over it; render-time "
               "generation (shellnoise reference) holds the regions rays reach")]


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
    if args.estimate:
        for line in estimate_lines(load(args.scene)):
            print(line)
        return 0
    if not args.output:
        from ..scene import SceneError
        raise SceneError("--output: expected an .npz file to write (or --estimate)")
    st, _ = export(load(args.scene), args.output)
    print(f"{args.output}: {st['cells']} cells, {st['impulses']} impulses, {st['gaussians']} "
          f"Gaussians")
    print(f"memory: definition {st['definition_bytes'] / 1e6:.3f} MB (cells + tables) versus "
          f"explicit list {st['explicit_bytes'] / 1e6:.3f} MB (13 float32 per Gaussian), ratio "
          f"{st['explicit_bytes'] / max(st['definition_bytes'], 1):.1f}x")
    print(f"time: cells + fields {st['cells_seconds']:.2f} s, impulses + Gaussians "
          f"{st['impulses_seconds']:.2f} s")
    return 0
