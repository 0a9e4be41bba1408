"""Errors of an image against a reference, from well-kept libraries where they exist.

All inputs are linear-radiance float images (H, W, 3) in linear sRGB primaries, the format
every renderer of the project returns. The metrics:

- ``rmse``: root mean square of the difference over all pixels and channels (linear radiance).
- ``psnr``: 10 log10(PEAK^2 / mse), PEAK = 1 (radiance of a white emitter, the scenes' scale);
  capped at ``PSNR_MAX`` dB so that identical images give a finite number (JSON has no inf).
- ``ssim``: scikit-image ``structural_similarity`` of the images clipped to [0, 1]
  (data_range 1, channels averaged, Gaussian-free 7x7 window or smaller on tiny images).
- ``flip``: mean of NVIDIA's LDR-FLIP (``flip_evaluator``), the images clipped to [0, 1] and
  given as linear (``inputsRGB=False``), 67 pixels per degree (FLIP's default viewing setup).
- ``de_mean`` / ``de_p95``: mean and 95th percentile of CIEDE2000 (colour-science) between the
  images' CIE Lab (D65, linear sRGB -> XYZ -> Lab, clipped to >= 0 first).

``ERROR_OF`` turns each into an error (lower is better) for Pareto fronts: ssim -> 1 - ssim,
psnr -> -psnr.
"""
from __future__ import annotations

import numpy as np

PEAK = 1.0
PSNR_MAX = 200.0
FLIP_PPD = 67.0
METRICS = ("rmse", "psnr", "ssim", "flip", "de_mean", "de_p95")
ERROR_METRICS = ("rmse", "flip", "de_mean", "de_p95", "dssim")   # what fronts are made of
LABEL = {"rmse": "RMSE (linear)", "psnr": "PSNR (dB)", "ssim": "SSIM", "flip": "mean FLIP",
         "de_mean": "mean CIEDE2000", "de_p95": "p95 CIEDE2000", "dssim": "1 - SSIM"}


def error_value(metrics: dict, name: str) -> float:
    """The error (lower is better) named ``name`` from a dict of :func:`compare` results."""
    if name == "dssim":
        return 1.0 - metrics["ssim"]
    if name == "psnr":
        return -metrics["psnr"]
    return metrics[name]


def _check(ref, img):
    ref = np.asarray(ref, np.float64)
    img = np.asarray(img, np.float64)
    if ref.shape != img.shape or ref.ndim != 3 or ref.shape[2] != 3:
        raise ValueError(f"images must both be (H, W, 3), got {ref.shape} and {img.shape}")
    for name, a in (("reference", ref), ("image", img)):
        bad = ~np.isfinite(a)
        if bad.any():
            raise ValueError(f"{name} has {int(bad.sum())} non-finite values")
    return ref, img


def rmse(ref, img) -> float:
    ref, img = _check(ref, img)
    return float(np.sqrt(np.mean((img - ref) ** 2)))


def psnr(ref, img) -> float:
    mse = rmse(ref, img) ** 2
    if mse <= PEAK ** 2 * 10 ** (-PSNR_MAX / 10):
        return PSNR_MAX
    return float(10 * np.log10(PEAK ** 2 / mse))


def ssim(ref, img) -> float:
    from skimage.metrics import structural_similarity
    ref, img = _check(ref, img)
    win = min(7, min(ref.shape[:2]))
    win -= 1 - win % 2                       # odd
    if win < 3:
        raise ValueError(f"image {ref.shape[:2]} too small for SSIM")
    return float(structural_similarity(np.clip(ref, 0, 1), np.clip(img, 0, 1), data_range=1.0,
                                       channel_axis=-1, win_size=win))


def flip_map(ref, img) -> tuple[np.ndarray, float]:
    """(per-pixel LDR-FLIP (H, W) in [0, 1], its mean)."""
    import flip_evaluator
    ref, img = _check(ref, img)
    m, mean, _ = flip_evaluator.evaluate(np.ascontiguousarray(np.clip(ref, 0, 1), np.float32),
                                         np.ascontiguousarray(np.clip(img, 0, 1), np.float32),
                                         "LDR", inputsRGB=False, applyMagma=False,
                                         parameters={"ppd": FLIP_PPD})
    return np.asarray(m, np.float64).reshape(ref.shape[:2]), float(mean)


def flip(ref, img) -> float:
    return flip_map(ref, img)[1]


def lab(img) -> np.ndarray:
    """CIE Lab (D65) of a linear sRGB image."""
    import colour
    xyz = colour.sRGB_to_XYZ(np.clip(np.asarray(img, np.float64), 0, None),
                             apply_cctf_decoding=False)
    return colour.XYZ_to_Lab(xyz)


def ciede2000_map(ref, img) -> np.ndarray:
    """Per-pixel CIEDE2000 (H, W)."""
    import colour
    ref, img = _check(ref, img)
    return np.asarray(colour.delta_E(lab(ref), lab(img), method="CIE 2000"), np.float64)


def compare(ref, img) -> dict:
    """Every metric of ``img`` against ``ref``: {name: float} with the names of ``METRICS``."""
    ref, img = _check(ref, img)
    de = ciede2000_map(ref, img)
    return {"rmse": rmse(ref, img), "psnr": psnr(ref, img), "ssim": ssim(ref, img),
            "flip": flip(ref, img), "de_mean": float(de.mean()),
            "de_p95": float(np.percentile(de, 95))}


def error_maps(ref, img) -> dict:
    """Per-pixel error maps (H, W) float: ``abs`` (mean |difference| over channels, linear),
    ``flip`` (LDR-FLIP, in [0, 1]) and ``de`` (CIEDE2000)."""
    ref, img = _check(ref, img)
    return {"abs": np.abs(img - ref).mean(-1), "flip": flip_map(ref, img)[0],
            "de": ciede2000_map(ref, img)}
