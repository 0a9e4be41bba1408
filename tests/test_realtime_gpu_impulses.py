"""GPU impulses (realtime/shaders/impulses.comp, expand.comp) against the numpy specification."""
from types import SimpleNamespace

import numpy as np
import pytest

from mi_shellnoise.model import hashing, impulses as imp_mod
from mi_shellnoise.model.kernel import Kernel, euler_xyz_deg

moderngl = pytest.importorskip("moderngl")
from realtime import context, gaussians  # noqa: E402
from realtime.gpu_impulses import Generator  # noqa: E402
from realtime.renderer import Renderer  # noqa: E402


@pytest.fixture(scope="module")
def ctx():
    return context.create()


def test_hash_golden_values(ctx):
    cases = [(0, v, 0, 0, 0) for v in hashing.GOLDEN_PCG]
    cases += [(1, i, j, k, s) for (i, j, k, s) in hashing.GOLDEN_CELL_KEY]
    cases += [(2, key, n, 0, 0) for (key, n) in hashing.GOLDEN_RAND_U32]
    cases += [(3, key, s, 0, 0) for (key, s) in hashing.GOLDEN_LAYER_KEY]
    want = (list(hashing.GOLDEN_PCG.values()) + list(hashing.GOLDEN_CELL_KEY.values())
            + list(hashing.GOLDEN_RAND_U32.values()) + list(hashing.GOLDEN_LAYER_KEY.values()))
    args = np.zeros((len(cases), 2, 4), np.uint32)
    for n, (op, a, b, c, s) in enumerate(cases):
        args[n, 0] = [op, np.int64(a) & 0xFFFFFFFF, np.int64(b) & 0xFFFFFFFF, np.int64(c) & 0xFFFFFFFF]
        args[n, 1, 0] = s
    cs = context.compute(ctx, "hash_probe.comp")
    inp, out = ctx.buffer(args.tobytes()), ctx.buffer(reserve=4 * len(cases))
    inp.bind_to_storage_buffer(0)
    out.bind_to_storage_buffer(1)
    cs["n_items"].value = len(cases)
    cs.run(len(cases))
    got = np.frombuffer(out.read(), np.uint32)
    assert got.tolist() == want


def plane_cells(n=24, h=0.1, y0=0.037, tilt=0.0):
    """Hand-made cells straddling the plane through (0, y0, 0) with normal tilted by ``tilt``
    about x: every cube the plane cuts, with the cell centre projected on the plane."""
    i, j, k = np.meshgrid(np.arange(-n // 2, n // 2), np.arange(-8, 8), np.arange(-n // 2, n // 2),
                          indexing="ij")
    ijk = np.stack([i.ravel(), j.ravel(), k.ravel()], -1)
    N = np.array([0.0, np.cos(tilt), np.sin(tilt)])
    corners = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], float)
    sd = ((ijk[:, None, :] + corners[None]) * h - [0, y0, 0]) @ N
    ijk = ijk[(sd.min(1) < 0) & (sd.max(1) >= 0)]
    corner = ijk * h
    centre = corner + 0.5 * h
    P = centre - (((centre - [0, y0, 0]) @ N))[:, None] * N
    C = len(ijk)
    return ijk, P - corner, np.tile(N, (C, 1)), np.tile([1.0, 0.0, 0.0], (C, 1))


def fake_noise(lam=3.0, seed=7, tilt=0.3, profile=None, kernel=None, h=0.1):
    ijk, P_local, N, T = plane_cells(h=h, tilt=tilt)
    C = len(ijk)
    rng = np.random.default_rng(seed)
    fields = {"density": rng.uniform(0.3, 1.0, C), "bend": rng.uniform(0, 0.5, C),
              "spin": rng.uniform(-1, 1, C), "scale": rng.uniform(0.5, 1.0, (C, 3)),
              "tint": rng.uniform(0.5, 1.0, (C, 3))}
    params = imp_mod.ShellParams(cell_size=h, impulses_per_cell=lam, seed=seed,
                                 height=(0.0, 0.02), weight=(0.5, 1.5), spin_jitter=np.pi,
                                 bend_jitter=0.2, scale_jitter=0.3, profile_tiles=2.0)
    if kernel is None:
        kernel = Kernel([[0, 0, 0.01], [0.005, 0, 0.02]], euler_xyz_deg([[0, 0, 0], [30, 10, 5]]),
                        [[0.004, 0.003, 0.006], [0.005, 0.002, 0.0]], [1e-3, 2e-3],
                        [[1, 0.5, 0.2], [0.3, 0.6, 0.9]])
    prof = profile if profile is not None else np.ones((1, 1), np.float32)
    return SimpleNamespace(params=params, kernel=kernel, profile=prof, ijk=ijk, P_local=P_local,
                           N=N, T=T, fields=fields, h=h, cells=True, explicit=None,
                           count_table=lambda: imp_mod.count_table(lam))


def numpy_impulses(nz):
    return imp_mod.generate(nz.ijk, nz.h, nz.P_local, nz.N, nz.T, nz.fields, nz.params, nz.profile)


@pytest.mark.parametrize("profile", [None, "spot"])
def test_gpu_impulses_equal_numpy(ctx, profile):
    prof = None
    if profile == "spot":
        yy, xx = np.mgrid[0:16, 0:16]
        prof = np.exp(-((xx - 7.5) ** 2 + (yy - 7.5) ** 2) / 8.0).astype(np.float32)
    nz = fake_noise(profile=prof)
    gen = Generator(ctx, nz)
    gen.run_impulses()
    gen.run_expand()
    got, want = gen.read_impulses(), numpy_impulses(nz)
    assert len(want) > 50
    # the integer identity of every impulse: exact set equality
    assert np.array_equal(got["cell"], want.cell) and np.array_equal(got["candidate"], want.candidate)
    h = nz.h
    assert np.abs(got["position"] - want.position).max() < 1e-5 * h
    assert np.abs(got["frame"] - want.frame).max() < 2e-6
    assert np.allclose(got["scale"], want.scale, rtol=1e-6)
    assert np.allclose(got["weight"], want.weight, rtol=1e-6)
    assert np.allclose(got["tint"], want.tint, rtol=1e-6)
    # Gaussians: same covariances and masses as to_gaussians
    gs = imp_mod.to_gaussians(want, nz.kernel)
    G = len(nz.kernel)
    rec = gen.read_gaussians().reshape(-1, 5, 4)
    rec = rec[(got["order"][:, None] * G + np.arange(G)).ravel()].astype(np.float64)
    ref = gaussians.pack(gs).reshape(-1, 5, 4).astype(np.float64)
    assert np.abs(rec[:, 0, :3] + gen.anchor - ref[:, 0, :3]).max() < 1e-5 * h
    assert np.allclose(rec[:, 0, 3], ref[:, 0, 3], rtol=1e-5)
    R = np.stack([rec[:, i, :3] for i in (1, 2, 3)], -1)
    assert np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max() < 1e-5        # orthonormal
    cov = lambda r, R: (R * r[:, 1:4, 3][:, None, :] ** 2) @ np.swapaxes(R, 1, 2)
    Rr = np.stack([ref[:, i, :3] for i in (1, 2, 3)], -1)
    c, cr = cov(rec, R), cov(ref, Rr)
    assert np.abs(c - cr).max() < 1e-5 * np.abs(cr).max()
    flat = ref[:, 3, 3] == 0                                     # the second Gaussian is a sheet
    assert flat.sum() == len(want) and np.all(np.min(rec[flat, 1:4, 3], 1) == 0)


def test_borderline_candidates_are_rare(ctx):
    """Float32 cell and density tests: differences only within ~1e-6 of a threshold."""
    for seed in range(3):
        nz = fake_noise(lam=8.0, seed=seed, tilt=0.7)
        gen = Generator(ctx, nz)
        gen.run_impulses()
        got, want = gen.read_impulses(), numpy_impulses(nz)
        a = set(zip(got["cell"].tolist(), got["candidate"].tolist()))
        b = set(zip(want.cell.tolist(), want.candidate.tolist()))
        assert len(a ^ b) <= max(1, len(b) // 10000), (seed, len(a ^ b), len(b))


def test_kernel_and_field_edits_regenerate_on_gpu(ctx):
    from mi_shellnoise.camera import Camera
    nz = fake_noise()
    cam = Camera(origin=(0.0, 1.2, 1.6), target=(0, 0, 0), resolution=(48, 40))
    r = Renderer(nz, cam)
    k2 = Kernel([[0, 0, 0.01]], np.eye(3)[None], [[0.006, 0.006, 0.003]], [3e-3], [[0.9, 0.1, 0.1]])
    r.update_kernel(k2)
    assert r.group == 1 and r.n_gaussians == r.generator.n_impulses
    imp = numpy_impulses(nz)
    mass = np.sort(r.generator.read_gaussians()[:, 3].astype(np.float64))
    assert np.allclose(mass, np.sort(imp_mod.to_gaussians(imp, k2).mass), rtol=1e-5)
    nz.fields["density"] = np.zeros(len(nz.ijk))
    r.update_fields()
    assert r.n_gaussians == 0
    img = r.render("oit")
    assert np.isfinite(img).all() and np.all(img[..., 3] == 0)


def test_noise_renders_like_its_numpy_gaussians(ctx):
    from mi_shellnoise.camera import Camera
    nz = fake_noise()
    cam = Camera(origin=(0.3, 0.9, 1.1), target=(0, 0, 0), resolution=(64, 48))
    a = Renderer(nz, cam).render("sorted")
    gs = imp_mod.to_gaussians(numpy_impulses(nz), nz.kernel)
    b = Renderer(gs, cam).render("sorted")
    assert np.isfinite(a).all() and a[..., 3].max() > 0.3
    assert np.abs(a - b).max() < 1e-3


@pytest.mark.parametrize("name", ["grass", "rings", "lichen"])
def test_example_scene_impulses_equal_numpy(ctx, name):
    """The GPU's impulse set of each small example scene is numpy's (cell, candidate) set."""
    import os
    from mi_shellnoise import scene as scene_mod
    path = os.path.join(os.path.dirname(__file__), "..", "validation", "scenes", name + ".toml")
    nz = scene_mod.load(path).noise()
    gen = Generator(ctx, nz)
    gen.run_impulses()
    got, want = gen.read_impulses(), nz.impulses()
    assert len(want) > 1000
    assert np.array_equal(got["cell"], want.cell) and np.array_equal(got["candidate"], want.candidate)
    assert np.abs(got["position"] - want.position).max() < 1e-4 * nz.h
    assert np.abs(got["frame"] - want.frame).max() < 2e-6


def test_layered_impulses_equal_numpy(ctx, tmp_path):
    """Two planes h/3 apart (two layers per cell, each its own stream): numpy's set."""
    import trimesh
    from mi_shellnoise import scene as scene_mod
    from mi_shellnoise.model import meshes
    a, b = meshes.plane((1.0, 1.0), 3), meshes.plane((1.0, 1.0), 3)
    b = trimesh.Trimesh(np.asarray(b.vertices) + [0, 0.1 / 3, 0], b.faces, process=False)
    trimesh.util.concatenate([a, b]).export(tmp_path / "layers.obj")
    (tmp_path / "s.toml").write_text(
        '[mesh]\nfile = "layers.obj"\n[shell]\ncell_size = 0.1\nimpulses_per_cell = 4.0\n'
        'height = [0.0, 0.02]\n[[shell.kernel]]\nscales = [0.01, 0.01, 0.02]\nmass = 1e-3\n')
    nz = scene_mod.load(str(tmp_path / "s.toml")).noise()
    assert nz.slot.max() == 1
    gen = Generator(ctx, nz)
    gen.run_impulses()
    got, want = gen.read_impulses(), nz.impulses()
    assert len(want) > 500
    assert np.isin(want.cell, np.nonzero(nz.slot == 1)[0]).mean() > 0.2
    assert np.array_equal(got["cell"], want.cell) and np.array_equal(got["candidate"], want.candidate)
    assert np.abs(got["position"] - want.position).max() < 1e-4 * nz.h
