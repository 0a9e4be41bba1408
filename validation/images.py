"""Image files of the suite: linear EXR for data, sRGB PNG for viewing, labelled grids.

Reading, writing (atomic), the sRGB encoding and false colour are ``mi_shellnoise.imageio``'s
(one image stack: ``imageio.read_exr`` returns (image, header) everywhere); this module adds
the suite's conventions (RGB only, a method's non-finite frame recorded as is) and its grids."""
from __future__ import annotations

import numpy as np

from mi_shellnoise import imageio


def write_exr(path, img: np.ndarray) -> None:
    """Linear float32 RGB EXR (``imageio.write_exr``; a non-finite frame is recorded as is)."""
    imageio.write_exr(path, np.asarray(img)[..., :3], check=False)


def write_png(path, rgb8: np.ndarray) -> None:
    """8-bit RGB PNG (``imageio.write_png``)."""
    imageio.write_png(path, rgb8, linear=False)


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
