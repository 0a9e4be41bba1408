"""Distribution profiles (paper Fig. 5, Locally Controlled Spot Noise): a periodic 2D intensity
image over a cell's tangent-plane coordinates that modulates where impulses survive.

One period of the image covers ``h / tiles`` of the tangent plane, centred on the cell centre's
projection (uv = 0.5 there; ``impulses`` spec step 2). Profiles are data:

    "uniform"                                       constant 1: uniformly random impulses
    {type = "spot", radius = 0.15, softness = 0.05} one bright disc at the centre: about one
                                                    impulse near each period's centre (semi-regular)
    {type = "stripes", width = 0.3, angle = 0}      bands across the period (rows of impulses)
    {type = "checker", cells = 2}                   alternating squares
    {type = "image", file = "p.npy" | "p.png"}      a grey image in [0, 1] (row 0 at v = 0)

Procedural profiles are rasterized at ``RESOLUTION``^2 (nearest lookup, as the ports do), so
the image is the one definition every renderer shares.
"""
from __future__ import annotations

import math

import numpy as np

RESOLUTION = 64
MAX_IMAGE_PIXELS = 4096 * 4096     # an image profile (refused before decoding beyond it)


class ProfileError(ValueError):
    pass


def _param(key, spec, name, default, lo, hi, lo_open=False, integer=False):
    """A profile parameter: a finite number (an integer) in [lo, hi] ((lo, hi])."""
    v = spec.get(name, default)
    ok = not isinstance(v, bool) and isinstance(v, int if integer else (int, float))
    if ok:
        try:
            x = float(v)
        except OverflowError:
            ok = False
        else:
            ok = math.isfinite(x) and lo <= x <= hi and not (lo_open and x == lo)
    if not ok:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        kind = "an integer" if integer else "a finite number"
        r = repr(v)
        raise ProfileError(f"{key}.{name}: expected {kind} in {rng}, got "
                           f"{r if len(r) < 60 else r[:60] + '...'}")
    return int(v) if integer else float(v)


def _grid(res):
    c = (np.arange(res) + 0.5) / res
    return np.meshgrid(c, c)    # u along columns, v along rows


def make(spec, base_dir: str = ".", limits=None, key: str = "shell.profile") -> np.ndarray:
    """The (H, W) float32 profile image of a scene's profile spec."""
    if spec is None or spec == "uniform":
        return np.ones((1, 1), np.float32)
    if not isinstance(spec, dict):
        raise ProfileError(f"{key}: expected \"uniform\" or a table with a type, got {spec!r}")
    kind = spec.get("type")
    allowed = {"spot": {"radius", "softness"}, "stripes": {"width", "angle"},
               "checker": {"cells"}, "image": {"file"}, "uniform": set()}
    if not isinstance(kind, str) or kind not in allowed:
        raise ProfileError(f"{key}.type: expected one of {sorted(allowed)}, got {kind!r}")
    extra = set(spec) - allowed[kind] - {"type"}
    if extra:
        raise ProfileError(f"{key}: unknown key(s) {sorted(extra)} for a {kind} profile; "
                           f"allowed: {sorted(allowed[kind])}")
    u, v = _grid(RESOLUTION)
    if kind == "uniform":
        img = np.ones((1, 1))
    elif kind == "spot":
        r = _param(key, spec, "radius", 0.15, 0.0, 0.5, lo_open=True)
        s = _param(key, spec, "softness", 0.05, 0.0, 1.0)
        d = np.hypot(u - 0.5, v - 0.5)
        img = np.clip((r + s - d) / max(s, 1e-9), 0, 1) if s > 0 else (d <= r) * 1.0
    elif kind == "stripes":
        w = _param(key, spec, "width", 0.3, 0.0, 1.0, lo_open=True)
        a = np.radians(_param(key, spec, "angle", 0.0, -3600.0, 3600.0))
        coord = (u - 0.5) * np.cos(a) + (v - 0.5) * np.sin(a) + 0.5
        img = ((coord - np.floor(coord)) < w) * 1.0
    elif kind == "checker":
        n = _param(key, spec, "cells", 2, 1, RESOLUTION, integer=True)
        img = ((np.floor(u * n) + np.floor(v * n)) % 2 == 0) * 1.0
    else:
        img = _load_image(key, spec.get("file"), base_dir, limits)
    img = np.asarray(img, np.float32)
    if not np.all(np.isfinite(img)) or img.min() < 0 or img.max() > 1:
        raise ProfileError(f"{key}: profile values must lie in [0, 1]")
    return img


def _load_image(key, file, base_dir, limits=None):
    from .. import files
    if not file:
        raise ProfileError(f"{key}.file: an image profile needs file = \"....npy\" or \"....png\"")
    try:
        path = files.input_path(base_dir, file, f"{key}.file", limits=limits)
        if path.endswith(".npy"):
            img = files.load_npy(path, f"{key}.file", MAX_IMAGE_PIXELS * 8,
                                 limits=limits).astype(np.float64)
        else:
            with files.load_image(path, f"{key}.file", MAX_IMAGE_PIXELS) as pic:
                img = np.asarray(pic.convert("L"), np.float64) / 255.0
    except files.FileError as e:
        raise ProfileError(str(e)) from None
    if img.ndim != 2 or min(img.shape) < 1:
        raise ProfileError(f"{key}.file: expected a 2D grey image, got shape {img.shape}")
    return img
