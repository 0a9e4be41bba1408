"""An empty noise (density 0 everywhere) renders the background in every Mitsuba method."""
import numpy as np
import pytest

from mi_shellnoise import scene as S


@pytest.mark.parametrize("method", ["ea", "lit", "volprim", "path"])
def test_empty_scene_is_the_background(method):
    pytest.importorskip("mitsuba")
    from mi_shellnoise.mitsuba.reference import Reference
    sc = S.load(S.example_scene("grass")).with_camera(resolution=(16, 12))
    sc.fields["density"] = 0.0
    if method in ("lit", "path"):
        sc.lights = [S.Light("directional", (0.0, -1.0, 0.0), (0, 0, 0), (2.0, 2.0, 2.0))]
        sc.material = S.Material((0.8, 0.8, 0.8), "isotropic")
    assert len(sc.noise().gaussians()) == 0
    img = Reference(sc, method).render(2, 0)
    assert img.shape == (12, 16, 3)
    assert np.allclose(img, np.asarray(sc.background, np.float32), atol=1e-6)
