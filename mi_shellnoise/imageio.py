"""Image and array files, written atomically through ``mi_shellnoise.files`` (temporary file
beside the output, then rename; the output's checks and permissions are that module's): an
interrupted write never leaves a half-written file behind.

EXR holds linear float32 RGB(A) with string attributes (spp, seed, scene hash...); PNG is
8-bit sRGB-encoded for viewing (linear values clipped to [0, 1], then the IEC 61966-2-1
piecewise transfer function; non-finite pixels shown magenta so that they cannot hide), the
same attributes as PNG text chunks.

Which format a command writes is decided by the output's suffix, in one place:
``image_format`` (``.exr``: OpenEXR, ``.png``: PNG; anything else, or no suffix, is refused in
one line naming the option, before any work) and ``write_image`` / ``read_image``, which every
command that writes an image goes through.
"""
from __future__ import annotations

import os

import numpy as np

from .files import atomic_path, save_npz as _save_npz


# suffix -> (format, what a user gets)
FORMATS = {".exr": ("exr", "OpenEXR, linear float32"), ".png": ("png", "8-bit sRGB PNG"),
           ".gif": ("gif", "animated GIF")}


class ImageFormatError(ValueError):
    """An output name whose suffix names no format the option writes (one line)."""


def image_format(path, option: str = "--output", allowed=("exr", "png")) -> str:
    """The format (``'exr'``, ``'png'``, ...) that the suffix of the output ``path`` names;
    ``ImageFormatError`` naming ``option``, the name and the suffixes it takes otherwise."""
    ext = os.path.splitext(os.fspath(path))[1]
    fmt = FORMATS.get(ext.lower(), (None,))[0]
    if fmt in allowed:
        return fmt
    want = " or ".join(f"{e} ({d})" for e, (f, d) in FORMATS.items() if f in allowed)
    got = f"the suffix {ext!r}" if ext else "no suffix"
    raise ImageFormatError(f"{option}: {os.fspath(path)}: expected a file name ending in "
                           f"{want}, got {got}")


def write_image(path, img: np.ndarray, header: dict | None = None, check: bool = True,
                inputs=(), option: str = "--output") -> None:
    """Write a linear image in the format its suffix names (``image_format``): EXR as is, PNG
    sRGB-encoded to 8 bits; ``header`` as EXR attributes or PNG text chunks."""
    if image_format(path, option) == "exr":
        write_exr(path, img, header, check=check, inputs=inputs)
    else:
        write_png(path, img, check=check, inputs=inputs, header=header)


def read_image(path):
    """(linear image (H, W, C) float32, header dict) of an EXR, or of a PNG (sRGB decoded:
    8-bit precision) with its text chunks."""
    if image_format(path, "image") == "exr":
        return read_exr(path)
    from PIL import Image
    with Image.open(os.fspath(path)) as im:
        hdr = {str(k): str(v) for k, v in getattr(im, "text", {}).items()}
        data = np.asarray(im.convert("RGB"), np.float64) / 255.0
    return srgb_decode(data).astype(np.float32), hdr


def read_header(path) -> dict:
    """The string attributes of an EXR or the text chunks of a PNG (without the pixels of a
    PNG)."""
    if image_format(path, "image") == "exr":
        return read_exr(path)[1]
    from PIL import Image
    with Image.open(os.fspath(path)) as im:
        return {str(k): str(v) for k, v in getattr(im, "text", {}).items()}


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
              inputs=(), layers: dict | None = None) -> None:
    """Linear float32 EXR of an (H, W, 3|4) image; ``header`` values are stored as strings.
    ``layers``: more images of the same size, stored as channels ``NAME.R``, ``NAME.G``...
    ``check``: refuse non-finite or negative pixels (``check_image``)."""
    import OpenEXR
    img = np.asarray(img, np.float32)
    chans = {}
    for prefix, im in [("", img)] + sorted((layers or {}).items()):
        im = np.asarray(im, np.float32)
        if check:
            check_image(im, os.fspath(path) + (f" ({prefix})" if prefix else ""))
        for k, c in enumerate("RGBA"[: im.shape[-1]]):
            chans[f"{prefix}.{c}" if prefix else c] = np.ascontiguousarray(im[..., k])
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for k, v in (header or {}).items():
        hdr[str(k)] = str(v)
    with atomic_path(path, inputs=inputs) as tmp:
        with OpenEXR.File(hdr, chans) as f:
            f.write(tmp)


def read_exr(path: str, layer: str = ""):
    """(image (H, W, C) float32, header dict of the string attributes); ``layer``: the image
    of that layer (``write_exr``'s ``layers``) instead of the main one (None where absent)."""
    return read_channels(path, [f"{layer}.{c}" if layer else c for c in "RGBA"])


def read_channels(path: str, names):
    """(the channels of ``names`` the EXR has, stacked (H, W, C) float32, or None; header)."""
    import OpenEXR
    with OpenEXR.File(os.fspath(path), separate_channels=True) as f:
        ch = f.channels()
        have = [n for n in names if n in ch]
        img = np.stack([np.asarray(ch[c].pixels, np.float32) for c in have], -1) if have \
            else None
        hdr = {k: v for k, v in f.header().items() if isinstance(v, str)}
    return img, hdr


def exr_info(path: str) -> tuple[int, int, list[str]]:
    """(width, height, channel names) from an EXR's header alone (nothing decoded)."""
    import OpenEXR
    with OpenEXR.File(os.fspath(path), header_only=True) as f:
        h = f.header()
        lo, hi = h["dataWindow"]
        names = [c.name for c in h.get("channels", [])]
    return int(hi[0]) - int(lo[0]) + 1, int(hi[1]) - int(lo[1]) + 1, names


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (the exact piecewise curve)."""
    x = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """sRGB-encoded [0, 1] -> linear [0, 1] (the inverse of ``srgb_encode``)."""
    x = np.clip(np.asarray(encoded, np.float64), 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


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
              inputs=(), header: dict | None = None) -> None:
    """PNG of a linear float image (sRGB-encoded) or, with ``linear=False``, of uint8 RGB.
    ``check``: refuse non-finite or negative pixels of a linear image (``check_image``);
    ``header``: string values stored as PNG text chunks."""
    from PIL import Image
    from PIL.PngImagePlugin import PngInfo
    if linear and check:
        check_image(img, os.fspath(path))
    data = to_srgb8(img) if linear else np.asarray(img, np.uint8)
    info = PngInfo()
    for k, v in (header or {}).items():
        info.add_text(str(k), str(v))
    with atomic_path(path, inputs=inputs) as tmp:
        Image.fromarray(data).save(tmp, format="PNG", pnginfo=info)


def save_npz(path: str, inputs=(), **arrays) -> None:
    _save_npz(path, inputs, **arrays)
