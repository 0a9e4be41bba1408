"""Kernels (docs/MODEL.md s1): the Euler convention, refused kernels, the extent bound."""
import numpy as np
import pytest

from mi_shellnoise.model.kernel import MAX_GAUSSIANS, Kernel, euler_xyz_deg


def test_euler_is_rz_ry_rx_of_right_handed_rotations():
    rng = np.random.default_rng(0)
    a, b, c = rng.uniform(-180, 180, 3)
    R = euler_xyz_deg([[a, b, c]])[0]
    Rx, Ry, Rz = (euler_xyz_deg([v])[0] for v in ([a, 0, 0], [0, b, 0], [0, 0, c]))
    assert np.allclose(R, Rz @ Ry @ Rx, atol=1e-14)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-14) and np.linalg.det(R) == pytest.approx(1)
    # right-handed: +90 about z takes x to y, about x takes y to z, about y takes z to x
    assert np.allclose(euler_xyz_deg([[0, 0, 90]])[0] @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    assert np.allclose(euler_xyz_deg([[90, 0, 0]])[0] @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    assert np.allclose(euler_xyz_deg([[0, 90, 0]])[0] @ [0, 0, 1], [1, 0, 0], atol=1e-15)


@pytest.mark.parametrize("gaussians, match", [
    ([], "1 to 8 Gaussians, got 0"),
    ([{"scales": (1, 1, 1)}] * (MAX_GAUSSIANS + 1), "1 to 8 Gaussians, got 9"),
    ([{"scales": (1, 1, 1)}, {"scales": (0, 0, 1)}], "gaussian 1: at most one scale may be 0"),
    ([{"scales": (1, -1, 1)}], "gaussian 0: scales must be >= 0"),
    ([{"scales": (1, 1, 1), "mass": -1}], "gaussian 0: mass must be >= 0"),
    ([{"scales": (1, 1, 1), "colour": (1, -0.1, 1)}], "gaussian 0: colour must be >= 0"),
    ([{"scales": (1, 1, 1), "offset": (0, np.nan, 0)}], "gaussian 0: offset must be finite"),
])
def test_bad_kernels_are_refused_naming_the_gaussian(gaussians, match):
    with pytest.raises(ValueError, match=match):
        Kernel.from_params(gaussians)


@pytest.mark.parametrize("rc", [1.0, 3.0, 4.5])
def test_extent_holds_every_truncated_gaussian_and_is_tight(rc):
    rng = np.random.default_rng(1)
    params = [{"offset": rng.normal(0, 0.02, 3), "rotation": rng.uniform(-180, 180, 3),
               "scales": rng.uniform(0.001, 0.01, 3)} for _ in range(3)]
    params.append({"offset": (0, 0, 0.03), "scales": (0.0, 0.004, 0.006)})   # a sheet
    k = Kernel.from_params(params)
    z = rng.normal(size=(20000, 3))
    z *= rc / np.linalg.norm(z, axis=1, keepdims=True)          # the truncation surface
    reach = max(np.max(np.linalg.norm(k.offset[g] + (k.rotation[g] @ (k.scale[g] * z).T).T,
                                      axis=1)) for g in range(len(k)))
    e = k.extent(rc)
    assert reach <= e * (1 + 1e-12)
    # tight for a Gaussian whose longest axis points along its offset
    k1 = Kernel.from_params([{"offset": (0, 0, 0.05), "scales": (0.001, 0.002, 0.01)}])
    assert k1.extent(rc) == pytest.approx(0.05 + rc * 0.01)
