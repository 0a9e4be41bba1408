"""The kernel preview: one kernel alone, seen from the side, made visible.

A kernel on its own is often nearly clear (its masses are sized for thousands of overlapping
kernels), so the preview multiplies every mass by one gain: the strongest Gaussian gets an
optical depth of ``TARGET_DEPTH`` through its centre, face on (along its thinnest axis:
a / (2 pi s_mid s_max); a sheet's face-on depth). A preview, not the model: the gain is shown
beside it. ``shellnoise demo`` renders it with the float64 oracle, the viewer with its
realtime renderer.
"""
from __future__ import annotations

import numpy as np

from .camera import Camera
from .model import impulses as imp_mod
from .model.gaussian import GaussianSet
from .model.kernel import Kernel

TARGET_DEPTH = 3.0


def preview_gain(kernel: Kernel) -> float:
    s = np.sort(kernel.scale, axis=1)[:, 1:]                 # the two largest scales
    tau = kernel.mass / (2 * np.pi * np.maximum(s[:, 0] * s[:, 1], 1e-300))
    return TARGET_DEPTH / max(float(tau.max()), 1e-300)


def kernel_preview(kernel: Kernel, truncation: float = 3.0,
                   resolution=(128, 128)) -> tuple[GaussianSet, Camera, float]:
    """(the kernel's Gaussians at the origin with the preview gain, a side camera, the gain)."""
    one = imp_mod.Impulses(np.array([-1]), np.array([0]), np.zeros((1, 3)), np.eye(3)[None],
                           np.ones((1, 3)), np.ones(1), np.ones((1, 3)))
    gs = imp_mod.to_gaussians(one, kernel, truncation)
    gain = preview_gain(kernel)
    gs.mass = gs.mass * gain
    e = kernel.extent(truncation)
    zc = float(np.mean(kernel.offset[:, 2]))
    cam = Camera((0.0, -3.2 * e, zc + 0.6 * e), (0.0, 0.0, zc), (0.0, 0.0, 1.0), 40.0,
                 tuple(resolution))
    return gs, cam, gain
