"""Previews of an image sequence: a labelled contact sheet (PNG) and an animated GIF, both
sRGB-encoded from the linear frames (``imageio.to_srgb8``) and written atomically."""
from __future__ import annotations

import math

import numpy as np

from . import imageio

MAX_SHEET = 64               # frames on a contact sheet (evenly picked from longer sequences)


def contact_sheet(path: str, frames: list, labels: list, columns: int | None = None,
                  min_cell: int = 96) -> None:
    """A grid of ``frames`` (linear (H, W, 3) arrays, same size), each labelled; frames
    smaller than ``min_cell`` pixels are enlarged (nearest) so that the sheet can be read."""
    from PIL import Image, ImageDraw
    if not frames:
        return
    if len(frames) > MAX_SHEET:
        pick = np.linspace(0, len(frames) - 1, MAX_SHEET).round().astype(int)
        frames, labels = [frames[i] for i in pick], [labels[i] for i in pick]
    cells = [imageio.to_srgb8(f) for f in frames]
    h, w = cells[0].shape[:2]
    s = max(1, math.ceil(min_cell / max(h, w)))
    h, w = h * s, w * s
    cols = columns or math.ceil(math.sqrt(len(cells)))
    rows = math.ceil(len(cells) / cols)
    bar, pad = 14, 2
    sheet = Image.new("RGB", (cols * (w + pad) + pad, rows * (h + bar + pad) + pad),
                      (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for k, (c, lab) in enumerate(zip(cells, labels)):
        x, y = pad + (k % cols) * (w + pad), pad + (k // cols) * (h + bar + pad)
        sheet.paste(Image.fromarray(c).resize((w, h), Image.NEAREST), (x, y + bar))
        draw.text((x + 1, y + 1), str(lab), fill=(0, 0, 0))
    with imageio.atomic_path(path) as tmp:
        sheet.save(tmp, format="PNG")


def animation(path: str, frames: list, fps: float, min_size: int = 128) -> None:
    """An endlessly looping GIF at ``fps`` (GIF delays are whole centiseconds: 1/fps rounded);
    small frames are enlarged (nearest) to at least ``min_size`` pixels."""
    from PIL import Image
    if not frames:
        return
    imgs = [Image.fromarray(imageio.to_srgb8(f)) for f in frames]
    w, h = imgs[0].size
    s = max(1, math.ceil(min_size / max(w, h)))
    if s > 1:
        imgs = [p.resize((w * s, h * s), Image.NEAREST) for p in imgs]
    delay = max(20, int(round(1000.0 / float(fps) / 10.0)) * 10)
    with imageio.atomic_path(path) as tmp:
        imgs[0].save(tmp, format="GIF", save_all=True, append_images=imgs[1:], duration=delay,
                     loop=0, optimize=False)
