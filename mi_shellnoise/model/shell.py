"""The shell texture: cells + baked fields + profile + kernel = the procedural noise definition.

``ShellNoise`` is what both renderers consume: per-cell arrays (``ijk``, ``P_local``, ``N``,
``T`` and the baked fields) plus a few scalars, the profile image and the kernel: a few bytes
per cell instead of the explicit list of Gaussians. ``impulses()`` and ``gaussians()`` expand it
with the numpy specification (``impulses``); the ports do the same on the device.
An explicit shell (``explicit``: a ``GaussianSet`` of explicit impulses, no mesh) has no cells.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import layout
from . import cells as cells_mod
from . import impulses as imp_mod
from .fields import KINDS, Field, FieldError
from .gaussian import GaussianSet
from .kernel import Kernel



class CellSizeError(ValueError):
    pass


@dataclass
class ShellNoise:
    params: imp_mod.ShellParams
    kernel: Kernel
    profile: np.ndarray
    cells: cells_mod.Cells | None = None
    T: np.ndarray | None = None
    fields: dict = field(default_factory=dict)    # per-cell density, bend, spin, scale, tint
    explicit: GaussianSet | None = None
    mesh: object = None
    field_defs: dict = field(default_factory=dict)
    limits: object = None          # resources.Limits of the scene (None: no budget check)
    progress: object = None          # progress.bar for long expansions (None: none shown)

    # the arrays the ports read -------------------------------------------------
    @property
    def h(self) -> float:
        return self.params.cell_size

    @property
    def ijk(self):
        return self.cells.ijk

    @property
    def P_local(self):
        return self.cells.P_local

    @property
    def N(self):
        return self.cells.N

    @property
    def slot(self):
        """(C,) layer number of each cell record (0: the cell's nearest layer)."""
        return self.cells.slot

    @property
    def cut(self):
        """(C, 4) open-boundary cuts (zeros: none), cell-local: see cells.shell_cells."""
        return self.cells.cut

    def __len__(self):
        return 0 if self.cells is None else len(self.cells)

    def count_table(self) -> np.ndarray:
        return imp_mod.count_table(self.params.impulses_per_cell)

    def check_resources(self, stage: str):
        """Refuse (``resources.ResourceError``) an expansion that cannot fit the memory budget
        of ``limits`` (``resources.Limits.check_shell``)."""
        if self.limits is not None:
            self.limits.check_shell(self, stage)

    def impulses(self) -> imp_mod.Impulses:
        if self.cells is None:
            raise ValueError("an explicit shell has no procedural impulses; use gaussians()")
        self.check_resources("impulses")
        return imp_mod.generate(self.cells.ijk, self.h, self.cells.P_local, self.cells.N,
                                self.T, self.fields, self.params, self.profile,
                                cut=self.cells.cut, slot=self.cells.slot,
                                progress=self.progress)

    def gaussians(self) -> GaussianSet:
        """The explicit world-space Gaussians of the noise (one row per Gaussian)."""
        if self.cells is None:
            return self.explicit
        self.check_resources("gaussians")
        return imp_mod.to_gaussians(self.impulses(), self.kernel, self.params.truncation)

    def definition_bytes(self) -> int:
        """Memory of the procedural definition as the ports hold it (cells + tables)."""
        if self.cells is None:
            return explicit_bytes(len(self.explicit))
        return layout.definition_bytes(len(self), self.profile.size, len(self.kernel))

    def bake(self, time: float | None = None):
        """(Re)evaluate the fields at every cell's surface point, e.g. a wind field at ``time``."""
        self.fields, self.T = bake_fields(self.field_defs, self.cells, self.mesh, time,
                                          self.params, self.kernel)
        return self

    def check_cell_size(self):
        check_cell_size(self.params, self.kernel, float(np.max(self.fields["scale"])))


def check_derived(params, kernel, scale, colour, P=None):
    """The Gaussians the fields make must stay in range (``impulses.derived_fault``):
    refused (``FieldError`` naming the field) rather than rendered as nothing or as NaN."""
    w = max(abs(float(v)) for v in params.weight)
    fault = imp_mod.derived_fault(kernel, scale, w, colour, params.scale_jitter)
    if fault is not None:
        i, name, msg = fault
        key = "fields.scale" if name == "scale" else "fields.colour"
        val = (scale if name == "scale" else colour)[i]
        at = "" if P is None else f" at x = {_short(P[i])}"
        raise FieldError(f"{key}: {_short(val)}{at} {msg}")


def bake_fields(field_defs: dict, cells, mesh, time: float | None = None, params=None,
                kernel=None):
    """(fields, T): the control fields evaluated at the cells' surface points (density in
    [0, 1], bend and spin in radians, scale, tint; per-cell arrays) and the tangent frames
    (docs/MODEL.md s7); the same values for any subset of a shell's cells. With ``params``
    and ``kernel``, the Gaussians they make are checked in range (``check_derived``)."""
    c, m = cells, mesh
    P, N = c.P, c.N
    faces = np.asarray(m.faces) if m is not None else None
    ev = {k: f.eval(P, N, c.face, c.bary, faces, time) for k, f in field_defs.items()}
    d = ev["density"][:, 0]
    fields = {
        "density": np.clip(d, 0.0, 1.0),
        "bend": np.radians(ev["bend"][:, 0]),
        "spin": np.radians(ev["spin"][:, 0]),
        "scale": ev["scale"],
        "tint": ev["colour"],
    }
    if np.any(ev["scale"] <= 0):
        bad = np.nonzero(np.any(ev["scale"] <= 0, 1))[0][0]
        raise FieldError(f"fields.scale: must be > 0, got {ev['scale'][bad].tolist()} at "
                         f"x = {P[bad].tolist()}")
    if np.any(ev["colour"] < 0):
        raise FieldError("fields.colour: must be >= 0")
    if params is not None and kernel is not None:
        check_derived(params, kernel, ev["scale"], ev["colour"], P)
    return fields, cells_mod.tangent_frame(N, ev.get("orientation"))


def check_cell_size(params, kernel: Kernel, max_scale: float):
    """The kernel must stay within its cell's neighbours (docs/MODEL.md s9): its reach <= h."""
    reach = max_scale * (1 + params.scale_jitter) * kernel.extent(params.truncation)
    if reach > params.cell_size * (1 + 1e-12):
        raise CellSizeError(
            f"shell.cell_size = {params.cell_size:g} is too small for the kernel: a kernel "
            f"reaches {reach:.6g} from its impulse (largest scale x (1 + scale_jitter) x kernel "
            f"extent at truncation {params.truncation:g}) and must stay within its cell's "
            f"neighbours; the smallest valid cell_size is {reach:.6g}")


def _short(v) -> str:
    return "[" + ", ".join(f"{float(x):.6g}" for x in np.ravel(v)) + "]"


def explicit_bytes(n_gaussians: int) -> int:
    """Memory of an explicit Gaussian list: mean 3 + covariance 6 + mass 1 + colour 3 floats."""
    return int(n_gaussians) * 13 * 4


def parse_fields(field_specs: dict, mesh=None, base_dir: str = ".", limits=None) -> dict:
    """The scene's ``[fields]`` as ``fields.Field`` objects, defaults filled in (fields.KINDS);
    per-vertex fields checked against ``mesh``'s file vertices when it is given; files read
    under ``limits``."""
    vmap = mesh.metadata.get("vertex_map") if mesh is not None else None
    nsrc = mesh.metadata.get("source_vertices") if mesh is not None else None
    out = {}
    for name, (comps, default) in KINDS.items():
        spec = field_specs.get(name, default)
        if spec is not None:
            out[name] = Field(name, spec, comps, base_dir, nsrc, vmap, limits)
    return out


def build(mesh, params: imp_mod.ShellParams, kernel: Kernel, field_specs: dict, profile,
          base_dir: str = ".", time: float | None = None, cells=None,
          limits=None, progress=None) -> ShellNoise:
    """Cells over ``mesh`` and fields baked at them: the procedural definition. ``cells``:
    those cells instead of new ones (an edit that keeps them: new parameters or fields);
    ``limits``: the scene's ``resources.Limits`` (the sandbox of field files, the memory
    budget; None: the scene's own folder, no budget); ``progress``:
    shown while the cells and impulses are made (``cells.shell_cells``)."""
    defs = parse_fields(field_specs, mesh, base_dir, limits)
    if defs["scale"].kind == "constant":      # fail before paying for the cells
        check_cell_size(params, kernel, float(np.max(defs["scale"].value)))
        if defs["colour"].kind == "constant":
            check_derived(params, kernel, defs["scale"].value[None], defs["colour"].value[None])
    sn = ShellNoise(params, kernel, profile, mesh=mesh, field_defs=defs, limits=limits,
                    progress=progress)
    sn.cells = cells_mod.shell_cells(mesh, params.cell_size, params.height, progress) \
        if cells is None else cells
    sn.bake(time)
    sn.check_cell_size()
    return sn
