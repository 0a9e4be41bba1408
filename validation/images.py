"""Image files of the suite: linear EXR for data, sRGB PNG for viewing, labelled grids."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def write_exr(path, img: np.ndarray) -> None:
    """Linear float32 RGB EXR (ZIP compressed)."""
    import OpenEXR
    img = np.ascontiguousarray(np.asarray(img, np.float32))
    chans = {c: np.ascontiguousarray(img[..., k]) for k, c in enumerate("RGB")}
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with OpenEXR.File(hdr, chans) as f:
        f.write(str(path))


def read_exr(path) -> np.ndarray:
    """(H, W, 3) float32 from an RGB EXR."""
    import OpenEXR
    with OpenEXR.File(str(path), separate_channels=True) as f:
        ch = f.channels()
        return np.stack([np.asarray(ch[c].pixels, np.float32) for c in "RGB"], -1)


def srgb8(img: np.ndarray) -> np.ndarray:
    """Linear radiance -> 8-bit sRGB (clipped to [0, 1]; non-finite pixels shown magenta)."""
    img = np.asarray(img, np.float64)
    bad = ~np.all(np.isfinite(img), -1)
    x = np.clip(np.nan_to_num(img, nan=0.0, posinf=1.0, neginf=0.0), 0, 1)
    x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    out = np.round(x * 255).astype(np.uint8)
    out[bad] = (255, 0, 255)
    return out


def heat(err: np.ndarray, vmax: float, cmap: str = "magma") -> np.ndarray:
    """8-bit RGB false colour of a scalar map in [0, vmax]."""
    from matplotlib import colormaps
    v = np.clip(np.nan_to_num(np.asarray(err, np.float64)) / max(vmax, 1e-30), 0, 1)
    return np.round(colormaps[cmap](v)[..., :3] * 255).astype(np.uint8)


def write_png(path, rgb8: np.ndarray) -> None:
    from PIL import Image
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(rgb8, np.uint8)).save(str(path))


def grid(cells, labels, columns: int, scale: int = 1, pad: int = 2) -> np.ndarray:
    """Labelled grid of 8-bit images (all the same size), upscaled ``scale`` times (nearest)."""
    from PIL import Image, ImageDraw
    cells = [np.repeat(np.repeat(c, scale, 0), scale, 1) for c in cells]
    h, w = cells[0].shape[:2]
    bar = 14
    rows = (len(cells) + columns - 1) // columns
    canvas = Image.new("RGB", (columns * (w + pad) + pad, rows * (h + bar + pad) + pad),
                       (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    for k, (c, lab) in enumerate(zip(cells, labels)):
        x = pad + (k % columns) * (w + pad)
        y = pad + (k // columns) * (h + bar + pad)
        canvas.paste(Image.fromarray(c), (x, y + bar))
        draw.text((x + 1, y + 1), str(lab)[: max(4, w // 6)], fill=(0, 0, 0))
    return np.asarray(canvas)
