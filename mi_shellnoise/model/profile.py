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

import os

import numpy as np

RESOLUTION = 64


class ProfileError(ValueError):
    pass


def _grid(res):
    c = (np.arange(res) + 0.5) / res
    return np.meshgrid(c, c)    # u along columns, v along rows


def make(spec, base_dir: str = ".", key: str = "shell.profile") -> np.ndarray:
    """The (H, W) float32 profile image of a scene's profile spec."""
    if spec is None or spec == "uniform":
        return np.ones((1, 1), np.float32)
    if not isinstance(spec, dict):
        raise ProfileError(f"{key}: expected \"uniform\" or a table with a type, got {spec!r}")
    kind = spec.get("type")
    allowed = {"spot": {"radius", "softness"}, "stripes": {"width", "angle"},
               "checker": {"cells"}, "image": {"file"}, "uniform": set()}
    if kind not in allowed:
        raise ProfileError(f"{key}.type: expected one of {sorted(allowed)}, got {kind!r}")
    extra = set(spec) - allowed[kind] - {"type"}
    if extra:
        raise ProfileError(f"{key}: unknown key(s) {sorted(extra)} for a {kind} profile; "
                           f"allowed: {sorted(allowed[kind])}")
    u, v = _grid(RESOLUTION)
    if kind == "uniform":
        img = np.ones((1, 1))
    elif kind == "spot":
        r, s = float(spec.get("radius", 0.15)), float(spec.get("softness", 0.05))
        if not (0 < r <= 0.5 and s >= 0):
            raise ProfileError(f"{key}: radius must be in (0, 0.5] and softness >= 0")
        d = np.hypot(u - 0.5, v - 0.5)
        img = np.clip((r + s - d) / max(s, 1e-9), 0, 1) if s > 0 else (d <= r) * 1.0
    elif kind == "stripes":
        w, a = float(spec.get("width", 0.3)), np.radians(float(spec.get("angle", 0.0)))
        if not 0 < w <= 1:
            raise ProfileError(f"{key}.width: expected a fraction in (0, 1], got {w}")
        coord = (u - 0.5) * np.cos(a) + (v - 0.5) * np.sin(a) + 0.5
        img = ((coord - np.floor(coord)) < w) * 1.0
    elif kind == "checker":
        n = int(spec.get("cells", 2))
        if n < 1:
            raise ProfileError(f"{key}.cells: expected an integer >= 1, got {n}")
        img = ((np.floor(u * n) + np.floor(v * n)) % 2 == 0) * 1.0
    else:
        img = _load_image(key, spec.get("file"), base_dir)
    img = np.asarray(img, np.float32)
    if not np.all(np.isfinite(img)) or img.min() < 0 or img.max() > 1:
        raise ProfileError(f"{key}: profile values must lie in [0, 1]")
    return img


def _load_image(key, file, base_dir):
    if not file:
        raise ProfileError(f"{key}.file: an image profile needs file = \"....npy\" or \"....png\"")
    path = os.path.join(base_dir, file)
    if not os.path.isfile(path):
        raise ProfileError(f"{key}.file: {path} not found")
    if path.endswith(".npy"):
        try:
            img = np.load(path, allow_pickle=False).astype(np.float64)
        except (ValueError, OSError) as e:
            raise ProfileError(f"{key}.file: cannot read {path} ({e})") from None
    else:
        from PIL import Image
        try:
            with Image.open(path) as im:
                img = np.asarray(im.convert("L"), np.float64) / 255.0
        except OSError as e:
            raise ProfileError(f"{key}.file: cannot read {path} as an image ({e})") from None
    if img.ndim != 2 or min(img.shape) < 1:
        raise ProfileError(f"{key}.file: expected a 2D grey image, got shape {img.shape}")
    return img
