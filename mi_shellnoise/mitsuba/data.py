"""Where the plugins get their kernels: a GaussianSet from an .npz or a scene TOML, expanded
into device records and a candidate grid (``Tracer``)."""
from __future__ import annotations

import os

from ..model.gaussian import GaussianSet
from .gaussian import GaussianRecords
from .grid import CandidateGrid
from .tracer import Tracer


def load_gaussians(path: str) -> GaussianSet:
    """World Gaussians of a scene file (.toml, through ``ShellNoise.gaussians()``) or of an
    .npz of ``gaussian_file`` (what ``shellnoise impulses`` writes)."""
    from .. import gaussian_file, scene as scene_mod
    if os.path.splitext(path)[1].lower() == ".npz":
        return gaussian_file.read(path)
    return scene_mod.load(path).noise().gaussians()


def build_tracer(gs: GaussianSet, cell_factor: float | None = None, centre=(0.0, 0.0, 0.0)) -> Tracer:
    """Device records + candidate grid of ``gs`` (means relative to ``centre``)."""
    return Tracer(GaussianRecords(gs, centre), CandidateGrid(gs, centre, cell_factor=cell_factor))


def memory(tracer: Tracer) -> dict:
    """Device bytes of a tracer: records, grid, and per Gaussian (a tracer over regions
    generated at render time: the bytes its resident regions take, at their peak so far)."""
    if tracer.grid.paged:
        p = tracer.grid.pool
        n = max(p.stats["gaussians generated"], 1)
        return {"gaussians": p.stats["gaussians generated"], "record_bytes": 0,
                "grid_bytes": p.stats["peak bytes"], "entries_per_gaussian": 0.0,
                "bytes_per_gaussian": p.stats["peak bytes"] / n,
                "total_bytes": p.stats["peak bytes"]}
    n = max(tracer.rec.count, 1)
    total = tracer.rec.nbytes + tracer.grid.nbytes
    return {"gaussians": tracer.rec.count, "record_bytes": tracer.rec.nbytes,
            "grid_bytes": tracer.grid.nbytes, "entries_per_gaussian": tracer.grid.entries / n,
            "bytes_per_gaussian": total / n, "total_bytes": total}
