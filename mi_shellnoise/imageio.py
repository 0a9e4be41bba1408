"""Image and array files, written atomically through ``mi_shellnoise.files`` (temporary file
beside the output, then rename; the output's checks and permissions are that module's): an
interrupted write never leaves a half-written file behind.

EXR holds linear float32 RGB(A) with string attributes (spp, seed, scene hash...); PNG is
sRGB-encoded for viewing (IEC 61966-2-1 piecewise transfer function, non-finite pixels shown
magenta so that they cannot hide).
"""
from __future__ import annotations

import os

import numpy as np

from .files import atomic_path, save_npz as _save_npz


class ImageBug(RuntimeError):
    """A renderer produced a non-finite or negative pixel from validated input."""


def check_image(img: np.ndarray, what: str = "image") -> None:
    """Refuse to write a radiance image with a non-finite or negative pixel: scenes are
    validated so that it cannot happen, so it is a bug, reported as one."""
    a = np.asarray(img)
    if a.dtype.kind != "f":
        return
    bad = ~np.isfinite(a)
    neg = a < 0
    if bad.any() or neg.any():
        idx = np.argwhere(bad | neg)[0]
        kind = "non-finite" if bad.any() else "negative"
        raise ImageBug(f"{what}: {int(bad.sum() + neg.sum())} {kind} pixel values (first at "
                       f"{tuple(int(i) for i in idx)}: {a[tuple(idx)]!r}); the input was "
                       "accepted, so this is a bug: please report it with the scene")


def write_exr(path: str, img: np.ndarray, header: dict | None = None, check: bool = True,
              inputs=()) -> None:
    """Linear float32 EXR of an (H, W, 3|4) image; ``header`` values are stored as strings.
    ``check``: refuse non-finite or negative pixels (``check_image``)."""
    import OpenEXR
    img = np.asarray(img, np.float32)
    if check:
        check_image(img, os.fspath(path))
    names = "RGBA"[: img.shape[-1]]
    chans = {c: np.ascontiguousarray(img[..., k]) for k, c in enumerate(names)}
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for k, v in (header or {}).items():
        hdr[str(k)] = str(v)
    with atomic_path(path, inputs=inputs) as tmp:
        with OpenEXR.File(hdr, chans) as f:
            f.write(tmp)


def read_exr(path: str):
    """(image (H, W, C) float32, header dict of the string attributes)."""
    import OpenEXR
    with OpenEXR.File(os.fspath(path), separate_channels=True) as f:
        ch = f.channels()
        names = [c for c in "RGBA" if c in ch]
        img = np.stack([np.asarray(ch[c].pixels, np.float32) for c in names], -1)
        hdr = {k: v for k, v in f.header().items() if isinstance(v, str)}
    return img, hdr


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (the exact piecewise curve)."""
    x = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def to_srgb8(img: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    img = np.asarray(img, np.float64)[..., :3]
    bad = ~np.all(np.isfinite(img), -1)
    out = np.round(srgb_encode(np.nan_to_num(img * exposure)) * 255).astype(np.uint8)
    out[bad] = (255, 0, 255)
    return out


def heat(err: np.ndarray, vmax: float, cmap: str = "magma") -> np.ndarray:
    """8-bit RGB false colour of a scalar map in [0, vmax] (error maps)."""
    from matplotlib import colormaps
    v = np.clip(np.nan_to_num(np.asarray(err, np.float64)) / max(vmax, 1e-30), 0, 1)
    return np.round(colormaps[cmap](v)[..., :3] * 255).astype(np.uint8)


def write_png(path: str, img: np.ndarray, linear: bool = True, check: bool = True,
              inputs=()) -> None:
    """PNG of a linear float image (sRGB-encoded) or, with ``linear=False``, of uint8 RGB.
    ``check``: refuse non-finite or negative pixels of a linear image (``check_image``)."""
    from PIL import Image
    if linear and check:
        check_image(img, os.fspath(path))
    data = to_srgb8(img) if linear else np.asarray(img, np.uint8)
    with atomic_path(path, inputs=inputs) as tmp:
        Image.fromarray(data).save(tmp, format="PNG")


def save_npz(path: str, inputs=(), **arrays) -> None:
    _save_npz(path, inputs, **arrays)
