"""What a shell will cost, estimated before anything large is allocated, and the budget it must fit.

Every stage of building and expanding a shell is estimated from the mesh (its triangles, area
and extent, or a procedural mesh's parameters before it is built), the cell size h, the
height range and the density, in a few milliseconds:

    mesh        the triangles (procedural: 20 4^s for a sphere of s subdivisions, 2 d^2 for
                a plane of d divisions, 2 a b for a torus of a x b sections)
    pieces      the triangles split until their edges are at most max(2 h, 4 reach)
                (cells.split_length), and the (piece, brick) rows that cut the enumeration
                into bricks
    cells       the cell records: (2 reach + 0.27 h) area / h^3 (the volume within reach of
                the surface, every layer of a layered mesh counted, up to the 2 cell layers a
                surface on a grid plane straddles; a half cylinder around open boundaries),
                capped by the grown bounding box; plus the
                bounded working set of one chunk (cells.PAIR_CHUNK pairs)
    definition  the records with their baked fields (what every renderer reads)
    impulses    numpy impulses: impulses_per_cell x area / h^2 at most (density <= 1)
    gaussians   numpy Gaussians: impulses x the kernel's Gaussians
    gpu         the realtime generator's buffers (impulses and Gaussians on the device)

The bytes per item are measured on this code (numpy float64 arrays and their transients;
``tests/test_resources.py`` holds them to the measured peaks). ``check`` compares a stage's
peak with the budget (``memory.budget``: ``--max-memory``, else a fraction of what the
process's limits leave) and raises ``ResourceError`` with one line naming the estimate, the
budget and the scene key to change. Cell coordinates must also fit the ports' 32-bit
integers, and the records the cap ``cells.MAX_CELLS``.
"""
from __future__ import annotations

import math

import numpy as np

from .memory import (FRACTION, ResourceError, budget, check_mesh_file, check_need,  # noqa: F401
                     fmt, parse_bytes, process_limits, set_budget)

# bytes per item (measured, rounded up): see the module docstring and tests/test_resources.py
MESH_BYTES_PER_FACE = 400    # trimesh arrays, cleaning (vertex merge), normals
PIECE_BYTES = 80             # a piece kept: corners and triangle
SPLIT_BYTES = 250            # a piece while _split makes it (its levels' copies)
ROW_BYTES = 24               # a (piece, brick) row kept: piece, brick, pair count
ROW_BUILD_BYTES = 80         # a row while the table is made and sorted
CHUNK_BYTES = 400 * (1 << 19)   # one chunk of cells.PAIR_CHUNK pairs in flight
RECORD_BYTES = 450           # a cell record while built (chunk parts, concatenation, sort)
DEFINITION_BYTES = 450       # a record with its fields, tangent and the bake's transients
IMPULSE_BYTES = 400          # numpy impulse (168 retained) + generate's transients
GAUSSIAN_BYTES = 400         # numpy Gaussian (160 retained) + to_gaussians' transients
GPU_IMPULSE_BYTES = 96       # realtime/gpu_impulses.py records
GPU_GAUSSIAN_BYTES = 80
INT32_LIMIT = 2 ** 31 - 2    # cell coordinates are int32 in the ports

def add_option(p) -> None:
    p.add_argument("--max-memory", dest="max_memory", default=None, metavar="SIZE",
                   help=f"memory budget for building shells and reading files, e.g. 8G "
                        f"(default: {FRACTION * 100:.0f}%% of what the process may still use: "
                        "the free memory, ulimit -v, the cgroup's limit); work estimated over "
                        "it is refused up front")


def procedural_faces(shape: str, args: dict) -> float:
    """Triangles of a procedural mesh from its parameters (meshes.PROCEDURAL)."""
    if shape == "sphere":
        return 20.0 * 4.0 ** float(args.get("subdivisions", 4))
    if shape in ("plane", "terrain"):
        return 2.0 * float(args.get("divisions", 1)) ** 2
    if shape == "torus":
        a, b = args.get("sections", (64, 32))
        return 2.0 * float(a) * float(b)
    return 0.0


def check_procedural(shape: str, args: dict, where: str = "", settings=None) -> None:
    """Refuse a procedural mesh too large to build, before building it."""
    faces = procedural_faces(shape, args)
    need = faces * MESH_BYTES_PER_FACE
    b, how = budget(settings)
    if need > b:
        key = {"sphere": "mesh.subdivisions", "plane": "mesh.divisions",
               "terrain": "mesh.divisions"}.get(shape, "mesh")
        raise ResourceError(f"{_at(where)}{key}: a {shape} of {faces:.3g} triangles needs about "
                            f"{fmt(need)} to build, over the memory budget of {fmt(b)} ({how}); "
                            f"lower {key}")


class Estimate(dict):
    """Stage -> (items, bytes at that stage's peak), with the inputs that produced them."""


def estimate(mesh, params, kernel_gaussians: int = 1, density: float = 1.0) -> Estimate:
    """Every stage's items and peak bytes for ``mesh`` (a cleaned trimesh) and ShellParams."""
    V = np.asarray(mesh.vertices, np.float64)
    F = np.asarray(mesh.faces, np.int64)
    h = float(params.cell_size)
    reach = max(abs(params.height[0]), abs(params.height[1])) + 0.5 * math.sqrt(3.0) * h
    tri = V[F]
    with np.errstate(over="ignore", invalid="ignore"):
        area_f = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        edge = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    area = float(np.sum(area_f))
    ext = float(np.max(np.abs(V))) if len(V) else 0.0
    est = Estimate(h=h, reach=reach, area=area, extent=ext)
    mesh_b = len(F) * MESH_BYTES_PER_FACE
    est["mesh"] = (len(F), mesh_b)
    # pieces: a triangle is halved L times, L the least with edge / 2^L <= the split length
    from .model.cells import BRICK, split_length
    with np.errstate(divide="ignore", invalid="ignore"):
        L = np.ceil(np.log2(np.maximum(edge / split_length(h, reach), 1.0)))
    L = np.where(np.isfinite(L), np.minimum(L, 40), 40)
    pieces_f = 4.0 ** L
    side = (edge / 2.0 ** L + 2 * reach) / h + 1               # a piece's box, in cells
    pieces = float(pieces_f.sum())
    rows = float(np.sum(pieces_f * (side / BRICK + 1) ** 3))
    kept = pieces * PIECE_BYTES + rows * ROW_BYTES
    est["pieces"] = (pieces, max(pieces * SPLIT_BYTES, pieces * PIECE_BYTES
                                 + rows * ROW_BUILD_BYTES))
    lo, hi = V.min(0) - reach, V.max(0) + reach
    box = float(np.prod(np.maximum(hi - lo, h)))
    # the volume within reach of the surface, in cells: 2 reach A / h^3 on average over the
    # grid's offsets; a surface on a grid plane holds 2 layers (2 h, not 1.73 h): + 0.27 h
    # an open boundary adds the half cylinder of radius reach around it (and a column of
    # cells where the boundary lies on a grid plane)
    e = np.sort(np.stack([F, np.roll(F, -1, axis=1)], -1).reshape(-1, 2), 1)
    key = e[:, 0] * max(len(V), 1) + e[:, 1]
    u, cnt = np.unique(key, return_counts=True)
    once = np.isin(key, u[cnt == 1])
    with np.errstate(over="ignore", invalid="ignore"):
        blen = float(np.sum(np.linalg.norm(V[e[once, 0]] - V[e[once, 1]], axis=1)))
    records = min((2 * reach + 0.27 * h) * area + (0.5 * math.pi * reach ** 2 + 0.8 * reach * h)
                  * blen, 4 * box) / h ** 3
    est["cells"] = (records, mesh_b + max(est["pieces"][1],
                                          kept + CHUNK_BYTES + records * RECORD_BYTES))
    est["definition"] = (records, mesh_b + records * DEFINITION_BYTES)
    imp = float(params.impulses_per_cell) * area / h ** 2 * min(max(density, 0.0), 1.0)
    est["impulses"] = (imp, est["definition"][1] + imp * IMPULSE_BYTES)
    gs = imp * kernel_gaussians
    est["gaussians"] = (gs, est["impulses"][1] + gs * GAUSSIAN_BYTES)
    est["gpu"] = (imp, est["definition"][1] + imp * GPU_IMPULSE_BYTES + gs * GPU_GAUSSIAN_BYTES)
    return est


def _cell_key(est, scaled: bool) -> str:
    if est["reach"] - 0.5 * math.sqrt(3.0) * est["h"] > est["h"]:
        return "shell.height"
    return "shell.cell_size" + (" (or mesh.scale)" if scaled else "")


def _at(where):
    return f"{where}: " if where else ""


def check_count(stage: str, n: float, need: float, where: str = "", settings=None) -> None:
    """Refuse ``n`` items of ``stage`` needing ``need`` bytes (a count known exactly)."""
    b, how = budget(settings)
    if need > b:
        raise ResourceError(f"{_at(where)}shell.impulses_per_cell (or shell.cell_size): {n:.3g} "
                            f"impulses need about {fmt(need)} for the {stage}, over the memory "
                            f"budget of {fmt(b)} ({how}); lower shell.impulses_per_cell or the "
                            "density, or raise shell.cell_size")


def check(est: Estimate, stage: str, scaled: bool = False, translated: bool = False,
          where: str = "", settings=None) -> None:
    """Raise ResourceError when ``stage`` (or its coordinates, or the cell cap) cannot fit
    the budget of ``settings`` (default: the current settings)."""
    try:
        _check(est, stage, scaled, translated, settings)
    except ResourceError as e:
        raise ResourceError(f"{_at(where)}{e}") from None


def _check(est, stage, scaled, translated, settings=None):
    from .model.cells import MAX_CELLS
    h = est["h"]
    if not (math.isfinite(est["extent"]) and (est["extent"] + est["reach"]) / h < INT32_LIMIT):
        key = "mesh.translate" if translated else ("shell.cell_size" + (" (or mesh.scale)"
                                                                        if scaled else ""))
        with np.errstate(over="ignore"):
            cells = est["extent"] / h
        raise ResourceError(f"{key}: the mesh reaches {est['extent']:.3g} from the origin, "
                            f"{cells:.3g} cells of side {h:g}: cell coordinates must stay under "
                            "2^31 (32-bit in the renderers); bring the mesh nearer the origin "
                            "or raise shell.cell_size")
    n, need = est[stage if stage != "gpu" else "gpu"]
    records = est["cells"][0]
    b, how = budget(settings)
    detail = (f"{records:.3g} cells of side {h:g} within reach {est['reach']:.3g} of a "
              f"surface of area {est['area']:.3g}")
    key = _cell_key(est, scaled)
    if key == "shell.height":
        fix = "lower the height range (it sets the reach)"
    if stage in ("cells", "definition") and records > MAX_CELLS:
        if key != "shell.height":
            fix = f"raise shell.cell_size to at least {_h_for(est, MAX_CELLS):.3g}"
        raise ResourceError(f"{key}: the shell would have about {detail}, over the cap of "
                            f"{MAX_CELLS} cells ({fmt(est['cells'][1])} to build); {fix}")
    if need > b:
        if stage in ("cells", "definition", "mesh", "pieces"):
            what = f"{detail}: about {fmt(need)} to build"
            if key != "shell.height":
                fix = f"raise shell.cell_size to about {_h_for(est, None, b):.3g}"
        else:
            key = "shell.impulses_per_cell (or shell.cell_size)"
            what = f"{n:.3g} {'impulses' if stage != 'gaussians' else 'Gaussians'}: about " \
                   f"{fmt(need)} for the {stage}"
            fix = "lower shell.impulses_per_cell or the density, or raise shell.cell_size"
        raise ResourceError(f"{key}: {what}, over the memory budget of {fmt(b)} ({how}); {fix}")


def _h_for(est, max_records=None, budget_bytes=None) -> float:
    """The cell size at which the records fit the cap or the bytes fit the budget (records
    ~ 1 / h^2 for a thin shell)."""
    records = est["cells"][0]
    if max_records is not None:
        ratio = records / max_records
    else:
        per = max(est["cells"][1] - est["mesh"][1] - CHUNK_BYTES, 1.0)
        ratio = per / max(budget_bytes - est["mesh"][1] - CHUNK_BYTES, 1.0)
    return est["h"] * max(ratio, 1.0) ** 0.5 * 1.05


class Limits:
    """What a scene may read and spend, for the code below this module (``files`` and the
    model import neither the settings nor the budget; they are handed one of these): the
    folders of ``settings`` (a ``settings.Settings``; None: the current ones) and checks
    against its memory budget, each raising ``ResourceError`` in one line."""

    def __init__(self, settings=None):
        from . import settings as settings_mod
        self.settings = settings if settings is not None else settings_mod.current()

    @property
    def allow_paths(self) -> tuple:
        return self.settings.allow_paths

    fmt = staticmethod(fmt)

    def check_need(self, need: float, what: str, where: str = "") -> None:
        check_need(need, what, where, self.settings)

    def check_mesh_file(self, path: str, size: int, text: bool, where: str = "") -> None:
        check_mesh_file(path, size, text, where, self.settings)

    def check_shell(self, shell, stage: str) -> None:
        """A shell's (``model.shell.ShellNoise``) expansion at ``stage`` within the budget."""
        if shell.mesh is None:
            return
        d = float(np.mean(shell.fields["density"])) if len(shell) else 0.0
        est = estimate(shell.mesh, shell.params, len(shell.kernel), d)
        check(est, stage, where=getattr(shell, "source", ""), settings=self.settings)
