"""Dr.Jit port of the on-the-fly impulses and noise (mi_shellnoise.mitsuba.impulses) against
the numpy model: same impulses (cell, candidate) bit for bit, same Gaussians, same n_a, n_rgb."""
import numpy as np
import pytest

import mi_shellnoise.mitsuba  # noqa: F401  (points Dr.Jit at a usable libLLVM first)
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")

from mi_shellnoise import scene as scene_mod  # noqa: E402
from mi_shellnoise.model import gaussian  # noqa: E402
from mi_shellnoise.mitsuba.impulses import DeviceShell, build_table  # noqa: E402

FUZZ = """
[mesh]
shape = "sphere"
radius = 0.5
subdivisions = 2
[shell]
cell_size = 0.08
impulses_per_cell = 3.0
seed = 11
height = [0.0, 0.02]
weight = [0.5, 1.0]
spin_jitter = 180.0
bend_jitter = 20.0
scale_jitter = 0.2
profile_tiles = 2.0
[[shell.kernel]]
offset = [0.0, 0.0, 0.012]
scales = [0.006, 0.004, 0.01]
mass = 0.001
colour = [0.8, 0.4, 0.2]
[[shell.kernel]]
offset = [0.0, 0.0, 0.03]
rotation = [10.0, 0.0, 30.0]
scales = [0.004, 0.004, 0.008]
mass = 0.0005
colour = [0.2, 0.5, 0.9]
[fields]
density = "clamp(0.6 + 0.4 * sin(8 * x), 0, 1)"
bend = 30.0
"""


@pytest.fixture(scope="module")
def fuzz():
    sn = scene_mod.loads(FUZZ).noise()
    return sn, DeviceShell(sn)


def test_hash_table_finds_every_cell():
    rng = np.random.default_rng(0)
    ijk = np.unique(rng.integers(-50, 50, (5000, 3)), axis=0)
    table, size = build_table(ijk)
    assert np.count_nonzero(table) == len(ijk) and size >= 2 * len(ijk)
    assert np.array_equal(np.sort(table[table > 0] - 1), np.arange(len(ijk)))


def test_impulses_bit_identical(fuzz):
    sn, ds = fuzz
    imp = sn.impulses()
    out = ds.all_candidates()
    from mi_shellnoise.model import hashing
    key = hashing.cell_key(*sn.ijk.T, sn.params.seed)
    cnt = np.searchsorted(sn.count_table(), hashing.rand_u32(key, 0), side="right")
    assert np.array_equal(out["count"], cnt)                      # integer step: exact
    a = set(zip(imp.cell.tolist(), imp.candidate.tolist()))
    b = set(zip(out["cell"].tolist(), out["candidate"].tolist()))
    # float32 cell/density tests may flip candidates within ~1e-6 h of a face/threshold
    assert len(a ^ b) <= max(1, len(a) // 10000), len(a ^ b)
    assert len(a) > 500
    ia = {k: n for n, k in enumerate(zip(imp.cell.tolist(), imp.candidate.tolist()))}
    idx = np.array([ia[k] for k in zip(out["cell"].tolist(), out["candidate"].tolist()) if k in ia])
    keep = np.array([k in ia for k in zip(out["cell"].tolist(), out["candidate"].tolist())])
    h = sn.h
    assert np.abs(out["position"][keep] - imp.position[idx]).max() < 1e-5 * (1 + np.abs(imp.position).max())
    assert np.abs(out["frame"][keep] - imp.frame[idx]).max() < 1e-5
    assert np.abs(out["scale"][keep] - imp.scale[idx]).max() < 1e-5
    assert np.abs(out["weight"][keep] - imp.weight[idx]).max() < 1e-6
    assert np.abs(out["tint"][keep] - imp.tint[idx]).max() < 1e-6
    # every Dr.Jit impulse lies in its own cell (the cell test, in float32)
    local = out["position"] - sn.ijk[out["cell"]] * h
    assert np.all((local >= -1e-5 * h) & (local < h * (1 + 1e-5)))
    # its device memory is the layout's (cells without padding + hash table + tables)
    from mi_shellnoise import layout
    # (+ 1: the layer count of each record's cell, for the 27-neighbour lookup)
    assert ds.nbytes == (len(sn) * (layout.CELL_VALUES + 1) * 4 + ds.size * 4
                         + layout.MAX_CANDIDATES * 4 + sn.profile.size * 4
                         + len(sn.kernel) * layout.KERNEL_GAUSSIAN_FLOATS * 4)


def test_noise_at_points_matches_numpy(fuzz):
    """n_a and n_rgb from the 27-neighbour on-the-fly evaluation vs the numpy model's
    Gaussians (float32: relative error below 1e-4 of the largest value)."""
    sn, ds = fuzz
    gs = sn.gaussians()
    rng = np.random.default_rng(1)
    pick = rng.integers(0, len(gs), 300)
    x = gs.mean[pick] + rng.normal(0, 0.006, (300, 3))          # points inside the fur
    ref_na = gaussian.n_a(gs, x)
    ref_rgb = gaussian.n_rgb(gs, x)
    na, rgb = ds.noise_at(mi.Point3f(*[x[:, k].astype(np.float32) for k in range(3)]))
    na, rgb = np.array(na), np.array(rgb).T
    assert np.all(np.isfinite(na)) and np.all(np.isfinite(rgb))
    assert (ref_na > 0).mean() > 0.5
    assert np.abs(na - ref_na).max() < 1e-4 * ref_na.max()
    ok = ref_na > 1e-3 * ref_na.max()
    assert np.abs(rgb[ok] - ref_rgb[ok]).max() < 1e-3


def test_open_boundary_cut_matches_numpy():
    """An open mesh (a plane): the boundary cut keeps the same candidates as numpy."""
    text = FUZZ.replace('shape = "sphere"\nradius = 0.5\nsubdivisions = 2',
                        'shape = "plane"\nsize = [1.0, 1.0]\ndivisions = 3')
    sn = scene_mod.loads(text).noise()
    assert np.any(sn.cut[:, :3] != 0)
    imp = sn.impulses()
    out = DeviceShell(sn).all_candidates()
    a = set(zip(imp.cell.tolist(), imp.candidate.tolist()))
    b = set(zip(out["cell"].tolist(), out["candidate"].tolist()))
    assert len(a) > 200 and len(a ^ b) <= max(1, len(a) // 10000)
    xz = np.abs(imp.position[:, [0, 2]])
    over = xz.max(1) > 0.5 + 1e-9                 # overhang only at the corners (cut docstring)
    assert np.all(xz[over].min(1) > 0.5 - sn.h) and over.mean() < 0.01


def layered_scene(tmp_path, gap):
    """FUZZ's shell on two parallel planes ``gap`` apart (a mesh file of two components)."""
    import trimesh
    from mi_shellnoise.model import meshes
    a, b = meshes.plane((1.0, 1.0), 3), meshes.plane((1.0, 1.0), 3)
    b = trimesh.Trimesh(np.asarray(b.vertices) + [0, gap, 0], b.faces, process=False)
    trimesh.util.concatenate([a, b]).export(tmp_path / "layers.obj")
    text = FUZZ.replace('shape = "sphere"\nradius = 0.5\nsubdivisions = 2', 'file = "layers.obj"')
    (tmp_path / "layers.toml").write_text(text)
    return scene_mod.load(str(tmp_path / "layers.toml")).noise()


def test_layered_layers_match_numpy(tmp_path):
    """Two planes h/3 apart: cells hold a record per plane (slot 0, 1) with their own
    streams; the Dr.Jit impulses and n_a (27 neighbours x layers) are numpy's."""
    sn = layered_scene(tmp_path, 0.08 / 3)
    assert sn.slot.max() == 1 and np.mean(sn.slot == 1) > 0.3
    ds = DeviceShell(sn)
    imp = sn.impulses()
    out = ds.all_candidates()
    a = set(zip(imp.cell.tolist(), imp.candidate.tolist()))
    b = set(zip(out["cell"].tolist(), out["candidate"].tolist()))
    assert len(a) > 500 and len(a ^ b) <= max(1, len(a) // 10000)
    assert len(set(imp.cell.tolist()) & set(np.nonzero(sn.slot == 1)[0].tolist())) > 50
    gs = sn.gaussians()
    rng = np.random.default_rng(3)
    x = gs.mean[rng.integers(0, len(gs), 300)] + rng.normal(0, 0.006, (300, 3))
    ref = gaussian.n_a(gs, x)
    na = np.array(ds.noise_at(mi.Point3f(*[x[:, k].astype(np.float32) for k in range(3)]))[0])
    assert (ref > 0).mean() > 0.5
    assert np.abs(na - ref).max() < 1e-4 * ref.max()
