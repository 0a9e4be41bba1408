"""The .npz of world Gaussians (mi_shellnoise.gaussian_file): what is written is read back, by
the scene loader and the Mitsuba loader alike; bad files are one clear error."""
import numpy as np
import pytest

from mi_shellnoise import gaussian_file as GF
from mi_shellnoise import scene as S
from mi_shellnoise.camera import Camera
from mi_shellnoise.model import gaussian as G
from mi_shellnoise.model import impulses as imp_mod
from mi_shellnoise.model.kernel import Kernel

from conftest import plane_cells


def _two_gaussian_kernels(truncation=2.0):
    """Impulses on a plane, each with a volume and a sheet: kernels of 2 Gaussians."""
    ijk, h, Pl, N, T, f = plane_cells(6)
    p = imp_mod.ShellParams(cell_size=h, impulses_per_cell=2.0, seed=4, spin_jitter=np.pi,
                            scale_jitter=0.2, truncation=truncation)
    imps = imp_mod.generate(ijk, h, Pl, N, T, f, p)
    k = Kernel.from_params([{"offset": (0, 0, 0.01), "rotation": (10, 20, 30),
                             "scales": (0.004, 0.006, 0.01), "mass": 2e-4, "colour": (1, .5, .2)},
                            {"offset": (0.005, 0, 0), "scales": (0.006, 0.0, 0.003),
                             "mass": 1e-4, "colour": (.2, .9, .3)}])
    return imp_mod.to_gaussians(imps, k, truncation)


def test_round_trip_keeps_kernels_sheets_and_truncation(tmp_path):
    gs = _two_gaussian_kernels(truncation=2.0)
    n_kernels = len(np.unique(gs.impulse))
    assert n_kernels > 20 and len(gs) == 2 * n_kernels and gs.flat.sum() == n_kernels
    cam = Camera((1.0, 2.0, 3.0), (0.0, 0.5, 0.0), (0.0, 1.0, 0.0), 33.0, (64, 48))
    path = str(tmp_path / "g.npz")
    GF.write(path, gs, cam, (0.1, 0.2, 0.3))
    back = GF.read(path)
    assert back.truncation == 2.0
    assert np.array_equal(back.impulse, gs.impulse)
    assert len(np.unique(back.impulse)) == n_kernels
    assert np.array_equal(back.flat, gs.flat)
    assert np.array_equal(back.mean, gs.mean) and np.array_equal(back.mass, gs.mass)
    assert np.array_equal(back.colour, gs.colour)
    assert np.allclose(back.covariance(), gs.covariance(), rtol=0, atol=1e-15)
    # the same Gaussians along rays: optical depths agree to float64 rounding
    rng = np.random.default_rng(0)
    for _ in range(20):
        o = rng.uniform(-0.6, 0.6, 3) + [0, 0, 1.0]
        d = rng.normal(0, 0.2, 3) + [0, 0, -1.0]
        a = G.optical_depth(gs, o, d, 0, 5)
        b = G.optical_depth(back, o, d, 0, 5)
        assert np.allclose(a, b, rtol=1e-9, atol=1e-300)
    c, bg = GF.read_camera(path)
    assert c == cam and bg == (0.1, 0.2, 0.3)


def test_scene_and_mitsuba_loaders_read_the_same(tmp_path):
    gs = _two_gaussian_kernels(truncation=2.0)
    GF.write(str(tmp_path / "g.npz"), gs)
    (tmp_path / "s.toml").write_text('[impulses]\nfile = "g.npz"\n')
    back = S.load(str(tmp_path / "s.toml")).noise().gaussians()
    assert back.truncation == 2.0 and np.array_equal(back.impulse, gs.impulse)
    from realtime.gaussians import group_size
    assert group_size(back) == group_size(gs) == 2
    # a scene that states another truncation is refused, naming both
    (tmp_path / "t.toml").write_text('[shell]\ntruncation = 3.0\n[impulses]\nfile = "g.npz"\n')
    with pytest.raises(S.SceneError, match=r"t\.toml: impulses\.file: .*truncated at 2, expected 3"):
        S.load(str(tmp_path / "t.toml")).noise()
    pytest.importorskip("drjit")
    from mi_shellnoise.mitsuba.data import load_gaussians
    m = load_gaussians(str(tmp_path / "g.npz"))
    assert m.truncation == 2.0 and np.array_equal(m.impulse, gs.impulse)


def test_files_without_the_optional_arrays_still_read(tmp_path):
    gs = _two_gaussian_kernels(truncation=3.0)
    np.savez(tmp_path / "old.npz", means=gs.mean, covariances=gs.covariance(), masses=gs.mass,
             colours=gs.colour)
    back = GF.read(str(tmp_path / "old.npz"), truncation=2.5)
    assert back.truncation == 2.5 and np.array_equal(back.flat, gs.flat)
    assert np.array_equal(back.impulse, np.arange(len(gs)))      # one Gaussian per kernel


@pytest.mark.parametrize("edit, match", [
    (lambda a: a.pop("masses"), "missing array"),
    (lambda a: a.update(masses=-a["masses"]), r"masses\[0\] has values .*in \[0, 1e\+06\]"),
    (lambda a: a.update(means=a["means"][:, :2]), r"means has shape \(\d+, 2\)"),
    (lambda a: a.update(impulse=a["impulse"].astype(float)), "impulse must be"),
    (lambda a: a.update(flat=~a["flat"]), "marked flat has a covariance of full rank"),
    (lambda a: a.update(truncation=np.float64(np.nan)), "truncation must be one positive number"),
    (lambda a: a.update(covariances=np.full_like(a["covariances"], np.inf)), "non-finite"),
    (lambda a: a.update(colours=np.array([{"a": 1}] * len(a["colours"]), dtype=object)),
     "holds object values, expected numbers"),
])
def test_bad_files_are_one_clear_error(tmp_path, edit, match):
    gs = _two_gaussian_kernels()
    GF.write(str(tmp_path / "g.npz"), gs)
    with np.load(tmp_path / "g.npz") as z:
        arrs = dict(z)
    edit(arrs)
    np.savez(tmp_path / "bad.npz", **arrs)
    with pytest.raises(GF.GaussianFileError, match=match) as e:
        GF.read(str(tmp_path / "bad.npz"))
    assert "bad.npz" in str(e.value)
