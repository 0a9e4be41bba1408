"""The cell-size rule and the neighbour rule (docs/MODEL.md s9)."""
import numpy as np
import pytest

from mi_shellnoise.model import impulses as imp
from mi_shellnoise.model import meshes, profile, shell
from mi_shellnoise.model.kernel import Kernel

KERNEL = Kernel.from_params([
    {"offset": (0.0, 0.0, 0.02), "rotation": (20, 40, 0), "scales": (0.004, 0.004, 0.009)},
    {"offset": (0.01, 0.0, 0.0), "scales": (0.006, 0.002, 0.0)}])


def test_cell_size_rule_refuses_below_the_reach_and_names_it():
    p = imp.ShellParams(cell_size=1.0, scale_jitter=0.2, truncation=2.5)
    reach = 1.5 * 1.2 * KERNEL.extent(2.5)
    shell.check_cell_size(imp.ShellParams(**{**p.__dict__, "cell_size": reach}), KERNEL, 1.5)
    with pytest.raises(shell.CellSizeError, match=f"smallest valid cell_size is {reach:.6g}"):
        shell.check_cell_size(imp.ShellParams(**{**p.__dict__, "cell_size": 0.999 * reach}),
                              KERNEL, 1.5)


def test_every_kernel_stays_within_the_27_cells_of_its_impulse():
    """At the smallest valid h, with bend, spin, scale jitter and height: each Gaussian's
    truncated support (its bounding sphere) lies in the 3x3x3 cells around its impulse's cell."""
    params = imp.ShellParams(cell_size=1.0, impulses_per_cell=4.0, seed=5, height=(-0.01, 0.01),
                             spin_jitter=np.pi, bend_jitter=np.radians(60), scale_jitter=0.3,
                             truncation=3.0)
    h = 1.2 * 1.3 * KERNEL.extent(3.0)
    params.cell_size = h
    sn = shell.build(meshes.sphere(0.4, 3), params, KERNEL,
                     {"scale": [1.2, "1.0 + 0.2 * (x > 0)", 1.0], "bend": 35.0},
                     profile.make("uniform"))
    imps = sn.impulses()
    gs = imp.to_gaussians(imps, KERNEL, params.truncation)
    assert len(imps) > 1000
    home = sn.ijk[imps.cell][gs.impulse]
    r = gs.support_radius()
    lo = np.floor((gs.mean - r[:, None]) / h).astype(np.int64)
    hi = np.floor((gs.mean + r[:, None]) / h).astype(np.int64)
    assert np.all(lo >= home - 1) and np.all(hi <= home + 1)
    # and the rule is not slack by much: some support reaches a neighbour cell
    assert np.any(lo < home) or np.any(hi > home)
