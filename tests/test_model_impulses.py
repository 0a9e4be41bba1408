"""Impulse generation (docs/MODEL.md s8, impulses.py spec): determinism, density, profile, far cells."""
import subprocess
import sys

import numpy as np
import pytest

from conftest import plane_cells
from mi_shellnoise.model import impulses
from mi_shellnoise.model import profile as pr


def digest(imp):
    import hashlib
    h = hashlib.sha256()
    for a in (imp.cell, imp.candidate, imp.position, imp.frame, imp.scale, imp.weight):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def test_count_table_is_a_capped_poisson_cdf():
    t = impulses.count_table(2.0)
    assert t.dtype == np.uint32 and np.all(np.diff(t.astype(np.int64)) >= 0)
    u = np.random.default_rng(0).integers(0, 2 ** 32, 200000, dtype=np.uint64).astype(np.uint32)
    n = np.searchsorted(t, u, side="right")
    assert abs(n.mean() - 6.0) < 0.03 and n.max() <= impulses.MAX_CANDIDATES
    with pytest.raises(ValueError):
        impulses.count_table(impulses.MAX_LAMBDA + 1)


def test_deterministic_across_runs_and_processes(plane):
    p = impulses.ShellParams(cell_size=0.1, impulses_per_cell=3.0, seed=9, height=(0, 0.02),
                       bend_jitter=0.3, scale_jitter=0.2)
    a, b = impulses.generate(*plane, p), impulses.generate(*plane, p)
    assert digest(a) == digest(b)
    code = ("import sys; sys.path.insert(0, 'tests'); from conftest import plane_cells;"
            "from mi_shellnoise.model import impulses; from test_model_impulses import digest;"
            "p = impulses.ShellParams(cell_size=0.1, impulses_per_cell=3.0, seed=9, height=(0, 0.02),"
            " bend_jitter=0.3, scale_jitter=0.2); print(digest(impulses.generate(*plane_cells(), p)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == digest(a)
    assert digest(impulses.generate(*plane, impulses.ShellParams(cell_size=0.1, impulses_per_cell=3.0,
                                                      seed=10))) != digest(a)


def test_impulses_per_area_and_inside_own_cell(plane):
    lam = 4.0
    imp = impulses.generate(*plane, impulses.ShellParams(cell_size=0.1, impulses_per_cell=lam, seed=1))
    n_area = 40 * 40                          # 4 x 4 of plane in 0.1 cells
    expect = lam * n_area
    # Poisson: sd = sqrt(expect); 5 sd bound with a fixed seed
    assert abs(len(imp) - expect) < 5 * np.sqrt(expect)
    ijk = plane[0][imp.cell]
    assert np.all(np.floor(imp.position / 0.1).astype(np.int64) == ijk)
    assert np.allclose(imp.position[:, 2], 0.0)


@pytest.mark.parametrize("d", [0.25, 0.6])
def test_density_keeps_expected_fraction(d):
    ijk, h, Pl, N, T, f = plane_cells(30)
    p = impulses.ShellParams(cell_size=h, impulses_per_cell=4.0, seed=2)
    full = impulses.generate(ijk, h, Pl, N, T, f, p)
    f = dict(f, density=np.full(len(ijk), d))
    kept = impulses.generate(ijk, h, Pl, N, T, f, p)
    # the kept set is the subset with u_3 < d: a binomial, bound 5 sd
    n = len(full)
    assert abs(len(kept) - d * n) < 5 * np.sqrt(n * d * (1 - d))
    key = set(zip(kept.cell.tolist(), kept.candidate.tolist()))
    assert key <= set(zip(full.cell.tolist(), full.candidate.tolist()))


def test_spot_profile_concentrates_impulses_at_cell_centres():
    ijk, h, Pl, N, T, f = plane_cells(30)
    p = impulses.ShellParams(cell_size=h, impulses_per_cell=8.0, seed=4)
    spot = pr.make({"type": "spot", "radius": 0.15, "softness": 0.0})
    uni = impulses.generate(ijk, h, Pl, N, T, f, p)
    sem = impulses.generate(ijk, h, Pl, N, T, f, p, profile=spot)
    # tangent-plane offset from the projected cell centre, in units of h
    def offs(imp):
        return (imp.position[:, :2] - (ijk[imp.cell][:, :2] + 0.5) * h) / h
    r_uni, r_sem = np.linalg.norm(offs(uni), axis=1), np.linalg.norm(offs(sem), axis=1)
    # a spot of radius 0.15 period (period = h / tiles = h, L = sqrt(3) h square): inside a cell
    # survivors lie within 0.15 h of the centre (nearest-sample rasterization: + 1 texel)
    assert np.all(r_sem <= 0.15 + 1.5 / pr.RESOLUTION)
    assert np.mean(r_uni) > 2 * np.mean(r_sem)
    frac = np.pi * 0.15 ** 2 / 3.0            # spot area / candidate square area (per period)
    assert len(sem) == pytest.approx(len(uni) * frac * 3.0, rel=0.15)


def test_far_from_origin_same_statistics_and_exact_local_positions():
    far = (1e5, -1e5, 1e5)
    ijk, h, Pl, N, T, f = plane_cells(20, far=far)
    p = impulses.ShellParams(cell_size=h, impulses_per_cell=4.0, seed=3)
    imp = impulses.generate(ijk, h, Pl, N, T, f, p)
    assert abs(len(imp) - 4.0 * 1600) < 5 * 80
    local = imp.position - ijk[imp.cell] * h
    assert np.all((local >= -1e-9) & (local < h + 1e-9))
    assert np.all(np.isfinite(imp.position))


def test_cells_far_from_origin_store_small_exact_local_points():
    """cells.shell_cells at 1e5 units: P_local lies in its cell (small numbers, exact in
    float32 ports) and ijk h + P_local is the closest surface point to float64 rounding."""
    from mi_shellnoise.model import cells, meshes
    m = meshes.plane((1.0, 1.0), 2)
    far = np.array([1e5, -1e5, 1e5])
    m.vertices = m.vertices + far
    cl = cells.shell_cells(m, 0.1)
    assert np.all((cl.P_local >= 0) & (cl.P_local <= 0.1))
    P = cl.ijk * 0.1 + cl.P_local
    assert np.abs(P[:, 1] - far[1]).max() < 1e-10           # on the plane y = -1e5
    centres = cl.centres()
    assert np.allclose(P[:, [0, 2]], np.clip(centres[:, [0, 2]], far[[0, 2]] - 0.5,
                                             far[[0, 2]] + 0.5), rtol=0, atol=1e-10)


def test_frames_are_rotations_and_bend_tilts_towards_tangent():
    ijk, h, Pl, N, T, f = plane_cells(5)
    f = dict(f, bend=np.full(len(ijk), np.radians(30)))
    p = impulses.ShellParams(cell_size=h, impulses_per_cell=3.0, seed=1, spin_jitter=np.pi)
    imp = impulses.generate(ijk, h, Pl, N, T, f, p)
    R = imp.frame
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12)
    up = R[:, :, 2]                            # the kernel's up axis in world space
    assert np.allclose(up, [np.sin(np.radians(30)), 0, np.cos(np.radians(30))], atol=1e-12)


def test_to_gaussians_mass_and_means():
    from mi_shellnoise.model.kernel import Kernel
    k = Kernel.from_params([{"offset": (0, 0, 0.01), "scales": (0.01, 0.01, 0.0), "mass": 2.0}])
    imp = impulses.Impulses(np.array([0]), np.array([0]), np.array([[1.0, 2, 3]]), np.eye(3)[None],
                      np.array([[2.0, 1, 1]]), np.array([-0.5]), np.ones((1, 3)))
    gs = impulses.to_gaussians(imp, k)
    assert np.allclose(gs.mean, [[1, 2, 3.01]]) and gs.mass[0] == pytest.approx(2.0 * 0.5 * 2.0)
    assert gs.flat[0]


def test_impulse_cap(monkeypatch):
    monkeypatch.setattr(impulses, "MAX_IMPULSES", 100)
    with pytest.raises(ValueError, match="cap"):
        impulses.generate(*plane_cells(10), impulses.ShellParams(cell_size=0.1, impulses_per_cell=4.0))


def test_explicit_impulse_frames_and_refusals():
    """An explicit impulse: axes are directions (normalized), rotation is Euler XYZ; its
    Gaussians are the generated impulses' (to_gaussians)."""
    from mi_shellnoise.model.kernel import Kernel, euler_xyz_deg
    k = Kernel.from_params([{"offset": (0, 0, 0.1), "scales": (0.02, 0.01, 0.03), "mass": 1.0}])
    a = impulses.explicit((1, 2, 3), scale=(2, 1, 1), axes=[[3, 0, 0], [0, 0, 2], [0, -1, 0]])
    assert np.allclose(a.frame[0], [[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    b = impulses.explicit((1, 2, 3), scale=(2, 1, 1), rotation=(90, 0, 0))
    assert np.allclose(a.frame, b.frame) and np.allclose(b.frame[0], euler_xyz_deg([[90, 0, 0]])[0])
    gs = impulses.to_gaussians(b, k)
    assert np.allclose(gs.mean, [[1, 2 - 0.1, 3]]) and gs.mass[0] == pytest.approx(2.0)
    for kw, match in (({"axes": [[1, 0, 0], [2, 0, 0], [0, 0, 1]]}, "axes: expected 3 independent"),
                      ({"scale": (1, 0, 1)}, r"scale: expected finite numbers in \[1e-09"),
                      ({"position": (1e308, 0, 0)}, r"position: expected finite numbers in"),
                      ({"tint": -1.0}, r"tint: expected finite numbers in \[0, 1e\+06\]"),
                      ({"weight": float("nan")}, "weight: expected finite")):
        with pytest.raises(ValueError, match=match):
            impulses.explicit(kw.pop("position", (0, 0, 0)), **kw)
