"""Image files of the suite: linear EXR for data, sRGB PNG for viewing, labelled grids.

Reading, the sRGB encoding and false colour are ``mi_shellnoise.imageio``'s (one image stack:
``imageio.read_exr`` returns (image, header) everywhere); this module adds the suite's grids.
Written atomically by ``mi_shellnoise.files``; a method's non-finite frame is recorded as is."""
from __future__ import annotations

import numpy as np

from mi_shellnoise.files import atomic_path


def write_exr(path, img: np.ndarray) -> None:
    """Linear float32 RGB EXR (ZIP compressed)."""
    import OpenEXR
    img = np.ascontiguousarray(np.asarray(img, np.float32))
    chans = {c: np.ascontiguousarray(img[..., k]) for k, c in enumerate("RGB")}
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp, OpenEXR.File(hdr, chans) as f:
        f.write(tmp)


def write_png(path, rgb8: np.ndarray) -> None:
    from PIL import Image
    with atomic_path(path) as tmp:
        Image.fromarray(np.asarray(rgb8, np.uint8)).save(tmp, format="PNG")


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
