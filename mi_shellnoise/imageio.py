"""Image and array files, written atomically (temporary file in the same folder, then rename):
an interrupted write never leaves a half-written file behind.

EXR holds linear float32 RGB(A) with string attributes (spp, seed, scene hash...); PNG is
sRGB-encoded for viewing (IEC 61966-2-1 piecewise transfer function, non-finite pixels shown
magenta so that they cannot hide).
"""
from __future__ import annotations

import contextlib
import os
import tempfile

import numpy as np


@contextlib.contextmanager
def atomic_path(path: str, suffix: str = ""):
    """Yield a temporary path next to ``path``; on success it is renamed to ``path``."""
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=suffix or
                               os.path.splitext(path)[1], dir=d)
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_exr(path: str, img: np.ndarray, header: dict | None = None) -> None:
    """Linear float32 EXR of an (H, W, 3|4) image; ``header`` values are stored as strings."""
    import OpenEXR
    img = np.asarray(img, np.float32)
    names = "RGBA"[: img.shape[-1]]
    chans = {c: np.ascontiguousarray(img[..., k]) for k, c in enumerate(names)}
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for k, v in (header or {}).items():
        hdr[str(k)] = str(v)
    with atomic_path(path) as tmp:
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


def write_png(path: str, img: np.ndarray, linear: bool = True) -> None:
    """PNG of a linear float image (sRGB-encoded) or, with ``linear=False``, of uint8 RGB."""
    from PIL import Image
    data = to_srgb8(img) if linear else np.asarray(img, np.uint8)
    with atomic_path(path) as tmp:
        Image.fromarray(data).save(tmp, format="PNG")


def save_npz(path: str, **arrays) -> None:
    with atomic_path(path, ".npz") as tmp:
        np.savez_compressed(tmp, **arrays)
