"""Metrics on known images: identical -> zero error, a known shift -> the known RMSE."""
import numpy as np
import pytest

from validation import images, metrics


def _img(seed=0, shape=(32, 40)):
    rng = np.random.default_rng(seed)
    base = rng.uniform(0.1, 0.8, shape + (3,))
    return base.astype(np.float32)


def test_identical_images_have_zero_error():
    a = _img()
    m = metrics.compare(a, a.copy())
    assert m["rmse"] == 0.0
    assert m["psnr"] == metrics.PSNR_MAX
    assert m["ssim"] == pytest.approx(1.0, abs=1e-12)
    assert m["flip"] == 0.0
    assert m["de_mean"] == pytest.approx(0.0, abs=1e-9)
    assert m["de_p95"] == pytest.approx(0.0, abs=1e-9)
    for v in m.values():
        assert np.isfinite(v)


def test_known_shift_gives_known_rmse_and_psnr():
    a = _img()
    for delta in (0.01, 0.05, 0.1):
        m = metrics.compare(a, a + delta)
        assert m["rmse"] == pytest.approx(delta, rel=1e-5)
        assert m["psnr"] == pytest.approx(-20 * np.log10(delta), rel=1e-5)
    # a shift on one channel of a quarter of the pixels: rmse = delta * sqrt(1/12)
    b = a.astype(np.float64).copy()
    b[:16, :20, 1] += 0.2
    assert metrics.rmse(a, b) == pytest.approx(0.2 / np.sqrt(12), rel=1e-6)


def test_errors_grow_with_the_difference():
    a = _img()
    rng = np.random.default_rng(1)
    noise = rng.normal(size=a.shape)
    prev = {k: -np.inf for k in ("rmse", "flip", "de_mean", "de_p95")}
    prev_ssim = 2.0
    for s in (0.01, 0.03, 0.1):
        m = metrics.compare(a, np.clip(a + s * noise, 0, None))
        for k in prev:
            assert m[k] > prev[k], k
            prev[k] = m[k]
        assert m["ssim"] < prev_ssim
        prev_ssim = m["ssim"]


def test_ciede2000_of_known_colours():
    # pure grey levels: CIEDE2000 between L* values with a = b = 0 is |dL| / S_L
    a = np.full((8, 8, 3), 0.18)
    b = np.full((8, 8, 3), 0.2)
    La, Lb = metrics.lab(a)[0, 0, 0], metrics.lab(b)[0, 0, 0]
    Lm = 0.5 * (La + Lb)
    SL = 1 + 0.015 * (Lm - 50) ** 2 / np.sqrt(20 + (Lm - 50) ** 2)
    assert metrics.ciede2000_map(a, b) == pytest.approx(abs(Lb - La) / SL, rel=1e-6)
    assert metrics.lab(np.ones((1, 1, 3)))[0, 0, 0] == pytest.approx(100.0, abs=1e-3)


def test_non_finite_input_is_refused():
    a = _img()
    b = a.copy()
    b[3, 4, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        metrics.compare(a, b)
    with pytest.raises(ValueError):
        metrics.compare(a, a[:, :-1])


def test_error_maps_shapes_and_zero():
    a = _img()
    maps = metrics.error_maps(a, a)
    for k, m in maps.items():
        assert m.shape == a.shape[:2], k
        assert np.all(m == 0) or np.allclose(m, 0, atol=1e-9), k
    maps = metrics.error_maps(a, a + 0.1)
    assert np.allclose(maps["abs"], 0.1, atol=1e-6)
    assert maps["flip"].max() <= 1.0 and maps["flip"].min() > 0


def test_exr_round_trip_and_png(tmp_path):
    a = _img(3)
    from mi_shellnoise import imageio
    images.write_exr(tmp_path / "a.exr", a)
    back, hdr = imageio.read_exr(tmp_path / "a.exr")          # the one reader of the project
    assert np.array_equal(back, a) and isinstance(hdr, dict)
    s = imageio.to_srgb8(np.array([[[0.0, 1.0, np.nan]]]))
    assert s[0, 0].tolist() == [255, 0, 255]
    assert imageio.to_srgb8(np.array([[[0.0, 1.0, 0.5]]]))[0, 0].tolist() == [0, 255, 188]
    g = images.grid([imageio.to_srgb8(a)] * 3, ["a", "b", "c"], columns=2, scale=2)
    images.write_png(tmp_path / "g.png", g)
    assert g.shape[1] == 2 * (80 + 2) + 2
