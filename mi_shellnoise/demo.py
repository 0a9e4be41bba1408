"""``shellnoise demo``: the main job on the embedded default scene (the fur bunny, Fig. 7).

Writes into the output folder: the generated Gaussians (``kernels.npz``, the format of
``shellnoise impulses``), a density slice through the fur across the surface (``density_slice``
EXR + PNG: n_a and n_rgb from the float64 model), a preview of the kernel by the float64 oracle
(``kernel_preview.png``), and, where the renderers are installed, a realtime frame and a
Mitsuba reference of the scene's camera with their difference (``realtime.*``,
``reference.*``).
"""
from __future__ import annotations

import importlib
import os
import time

import numpy as np

from . import imageio
from .camera import Camera
from .impulses_cli import export
from .model import oracle, spatial
from .scene import default_scene, load


def configure(p):
    p.add_argument("scene", nargs="?", default=None,
                   help="scene TOML (default: the embedded fur bunny)")
    p.add_argument("-o", "--output", default="shellnoise-demo", help="output folder")
    p.add_argument("--spp", type=int, default=16, help="reference samples per pixel")
    p.add_argument("--no-render", action="store_true",
                   help="only the model outputs (kernels, slice, kernel preview)")


def density_slice(sc, gs, res=256):
    """A slice across the shell at a surface point near the top of the mesh: u = tangent,
    v = normal, 4 cells wide."""
    sn = sc.noise()
    if sn.cells is None:
        c = gs.mean.mean(0)
        return spatial.slice_image(gs, c, (1, 0, 0), (0, 1, 0),
                                   2.5 * float(np.ptp(gs.mean, 0).max() + 1e-9), (res, res))
    P = sn.cells.P
    k = int(np.argmax(P[:, 1] - 0.3 * np.abs(P[:, 0])))
    n, t = sn.N[k], sn.T[k]
    size = 4 * sn.h
    return spatial.slice_image(gs, P[k] + 0.3 * size * n, t, n, size, (res, res),
                               sheet_thickness=size / res)


def kernel_preview(sc, res=128):
    from .model import impulses as im
    kern = sc.kernel() if sc.shell.get("kernel") else None
    if kern is None:
        return None
    imp = im.Impulses(np.array([0]), np.array([0]), np.zeros((1, 3)), np.eye(3)[None],
                      np.ones((1, 3)), np.ones(1), np.ones((1, 3)))
    gs = im.to_gaussians(imp, kern, sc.params().truncation)
    r = kern.extent(gs.truncation)
    cam = Camera((0.0, -3.2 * r, 0.55 * r), (0.0, 0.0, 0.45 * r), (0, 0, 1), 40.0, (res, res))
    gs.mass = gs.mass * 30.0 / max(gs.mass.max() / (np.prod(gs.scale[:, :2], 1).min() + 1e-30), 1)
    return oracle.render(gs, cam, background=(0.02, 0.02, 0.02))


def run(args):
    sc = load(args.scene) if args.scene else default_scene()
    out = args.output
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    st = export(sc, os.path.join(out, "kernels.npz"))
    print(f"{sc.name}: {st['cells']} cells, {st['impulses']} impulses, {st['gaussians']} "
          f"Gaussians in {st['cells_seconds'] + st['impulses_seconds']:.1f} s; definition "
          f"{st['definition_bytes'] / 1e6:.2f} MB vs explicit {st['explicit_bytes'] / 1e6:.2f} MB")
    gs = sc.noise().gaussians()
    na, rgb = density_slice(sc, gs)
    imageio.write_exr(os.path.join(out, "density_slice.exr"),
                      np.concatenate([rgb, na[..., None]], -1), {"shellnoise_content": "RGB: n_rgb, A: n_a"})
    vis = rgb * (1 - np.exp(-na / max(np.percentile(na[na > 0], 50), 1e-30) if np.any(na > 0)
                            else 0))[..., None]
    imageio.write_png(os.path.join(out, "density_slice.png"), vis)
    prev = kernel_preview(sc)
    if prev is not None:
        imageio.write_png(os.path.join(out, "kernel_preview.png"), prev)
    print(f"wrote {out}/kernels.npz, density_slice.exr/.png, kernel_preview.png "
          f"({time.perf_counter() - t0:.1f} s)")
    if not args.no_render:
        _render(sc, out, args.spp)
    return 0


def _render(sc, out, spp):
    """Realtime frame and reference, where those renderers exist in this build."""
    for mod, fn in (("realtime.demo", "demo_frame"), ("mi_shellnoise.reference", "demo_reference")):
        try:
            f = getattr(importlib.import_module(mod), fn)
        except (ImportError, AttributeError) as e:
            print(f"skipped {mod}.{fn}: not available in this build ({e})")
            continue
        f(sc, out, spp=spp)
