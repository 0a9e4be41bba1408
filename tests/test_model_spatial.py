"""Point values at many points (docs/MODEL.md s10) equal the brute-force sum over all Gaussians."""
import numpy as np

from mi_shellnoise.model import gaussian as G
from mi_shellnoise.model import spatial
from mi_shellnoise.model.kernel import euler_xyz_deg


def _set(n=300, seed=0):
    rng = np.random.default_rng(seed)
    s = rng.uniform(0.02, 0.2, (n, 3))
    s[::7, 2] = 0.0                                              # some sheets
    return G.GaussianSet(rng.uniform(-1, 1, (n, 3)), euler_xyz_deg(rng.uniform(-180, 180, (n, 3))),
                         s, rng.uniform(0.1, 1, n), rng.uniform(0, 1, (n, 3)))


def test_point_values_equal_brute_force():
    gs = _set()
    x = np.random.default_rng(1).uniform(-1.2, 1.2, (700, 3))
    na, rgb = spatial.point_values(gs, x, chunk=128)
    assert np.array_equal(na > 0, G.n_a(gs, x) > 0)
    assert np.allclose(na, G.n_a(gs, x), rtol=1e-12, atol=0)
    assert np.allclose(rgb, G.n_rgb(gs, x), rtol=1e-10, atol=1e-14)
    assert (na > 0).mean() > 0.3 and (na == 0).any()            # both cases are exercised


def test_slice_draws_sheets_only_when_asked():
    gs = G.GaussianSet(np.zeros((1, 3)), np.eye(3)[None], [[0.3, 0.3, 0.0]], [1.0], [[1, 0, 0]])
    na, _ = spatial.slice_image(gs, (0, 0, 0), (1, 0, 0), (0, 0, 1), 1.0, (16, 16))
    assert na.shape == (16, 16) and np.all(na == 0)
    na, rgb = spatial.slice_image(gs, (0, 0, 0), (1, 0, 0), (0, 0, 1), 1.0, (16, 16),
                                  sheet_thickness=0.02)
    assert na.max() > 0 and np.allclose(rgb[na > 0], [1, 0, 0])
    assert gs.scale[0, 2] == 0.0                                 # the input is not modified
