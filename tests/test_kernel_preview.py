"""The kernel preview (mi_shellnoise/kernel_preview.py), shared by the demo and the viewer: one gain
rule, the strongest Gaussian face on at the target depth, the kernel in view."""
import numpy as np
import pytest
from scipy.special import erf

from mi_shellnoise import kernel_preview as preview
from mi_shellnoise.model import gaussian as G
from mi_shellnoise.model.kernel import Kernel


def test_strongest_gaussian_has_the_target_depth_face_on():
    k = Kernel.from_params([
        {"offset": (0, 0, 0.01), "rotation": (30, 10, 0), "scales": (0.004, 0.002, 0.009), "mass": 2e-4},
        {"offset": (0, 0, 0.03), "scales": (0.006, 0.0, 0.003), "mass": 3e-4}])
    gs, cam, gain = preview.kernel_preview(k, truncation=2.5)
    depths = []
    for i in range(len(gs)):
        one = gs.subset([i])
        cov = one.covariance()[0]
        w, v = np.linalg.eigh(cov)
        axis = v[:, 0]                                       # the thinnest axis: face on
        o = one.mean[0] - 5 * axis
        depths.append(G.optical_depth(one, o, axis, 0, 10)[0])
    assert max(depths) == pytest.approx(preview.TARGET_DEPTH * erf(2.5 / np.sqrt(2)), rel=1e-9)
    assert np.allclose(gs.mass, k.mass * gain)
    # the camera looks at the kernel: every Gaussian's centre projects inside the image
    r, u, f = cam.basis()
    for m in gs.mean:
        d = m - np.asarray(cam.origin)
        x, y = d @ r / (d @ f), d @ u / (d @ f)
        t = np.tan(np.radians(cam.fov_y_deg) / 2)
        assert abs(x) < t and abs(y) < t
