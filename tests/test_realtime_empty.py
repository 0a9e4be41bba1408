"""An empty noise (density 0 everywhere) renders the background in every realtime method."""
import numpy as np
import pytest

from mi_shellnoise import scene as S


@pytest.mark.parametrize("explicit", [False, True])
def test_empty_scene_is_the_background(explicit):
    from realtime.renderer import METHODS, Renderer
    sc = S.load(S.example_scene("grass")).with_camera(resolution=(16, 12))
    sc.fields["density"] = 0.0
    sn = sc.noise()
    r = Renderer(sn.gaussians() if explicit else sn, sc.camera, sc.background)
    assert r.n_kernels == 0
    for m in METHODS:
        img = r.render(m)
        assert img.shape == (12, 16, 4) and np.all(np.isfinite(img))
        assert np.allclose(img[..., :3], sc.background, atol=1e-6) and np.all(img[..., 3] == 0)
    r.release()
