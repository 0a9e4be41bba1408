"""``shellnoise demo``: the main job on the embedded default scene (the fur bunny, Fig. 7).

Writes into the output folder: the generated Gaussians (``kernels.npz``, the format of
``shellnoise impulses``), a density slice through the fur across the surface (``density_slice``
EXR + PNG: n_a and n_rgb from the float64 model), a preview of the kernel by the float64 oracle
(``kernel_preview.png``), and, where the renderers are installed, a realtime frame and a
Mitsuba reference of the scene's camera with their difference (``realtime.*``,
``reference.*``: the scene file at its defaults, which both draw alike: a closed mesh's body
under its fur, unlit), and the production frame of
``validation/scenes/fur_bunny_lit.toml`` (``production.exr/.png``: body, floor, sky and sun,
``shellnoise_path``).
"""
from __future__ import annotations

import os
import time

import numpy as np

from .. import extras, files, imageio
from .impulses import export
from ..model import oracle, spatial
from ..scene import default_scene, load


OUTPUTS = ("kernels.npz", "density_slice.exr", "density_slice.png", "kernel_preview.png",
           "realtime.exr", "realtime.png", "reference.exr", "reference.png", "difference.png")


def configure(p):
    p.add_argument("scene", nargs="?", default=None,
                   help="scene TOML (default: the embedded fur bunny)")
    p.add_argument("-o", "--output", default="shellnoise-demo", help="output folder")
    p.add_argument("--spp", type=int, default=64, help="reference samples per pixel")
    p.add_argument("--no-render", action="store_true",
                   help="only the model outputs (kernels, slice, kernel preview)")
    p.add_argument("--production-spp", type=int, default=32,
                   help="samples per pixel of the production frame (fur_bunny_lit.toml)")
    p.add_argument("--no-production", action="store_true", help="skip the production frame")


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
    """The kernel alone by the float64 oracle (``preview``: the mass gain rule), or None."""
    from ..kernel_preview import kernel_preview as setup
    if not sc.shell.get("kernel"):
        return None
    gs, cam, _ = setup(sc.kernel(), sc.params().truncation, (res, res))
    return oracle.render(gs, cam, background=(0.02, 0.02, 0.02))


def run(args):
    sc = load(args.scene) if args.scene else default_scene()
    out = args.output
    if os.path.exists(out) and not os.path.isdir(out):
        raise files.FileError(f"-o: {out} exists and is not a folder; expected the output "
                              "folder")
    files.check_outputs([os.path.join(out, f) for f in OUTPUTS], sc.input_files(), where="-o")
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    st, gs = export(sc, os.path.join(out, "kernels.npz"))
    print(f"{sc.name}: {st['cells']} cells, {st['impulses']} impulses, {st['gaussians']} "
          f"Gaussians in {st['cells_seconds'] + st['impulses_seconds']:.1f} s; definition "
          f"{st['definition_bytes'] / 1e6:.2f} MB vs explicit {st['explicit_bytes'] / 1e6:.2f} MB")
    na, rgb = density_slice(sc, gs)
    imageio.write_exr(os.path.join(out, "density_slice.exr"),
                      np.concatenate([rgb, na[..., None]], -1), {"shellnoise_content": "RGB: n_rgb, A: n_a"})
    vis = rgb * (1 - np.exp(-na / max(np.percentile(na[na > 0], 50), 1e-30) if np.any(na > 0)
                            else 0))[..., None]
    imageio.write_png(os.path.join(out, "density_slice.png"), vis)
    wrote = "kernels.npz, density_slice.exr/.png"
    prev = kernel_preview(sc)
    if prev is not None:             # explicit scenes have no single kernel to preview
        imageio.write_png(os.path.join(out, "kernel_preview.png"), prev)
        wrote += ", kernel_preview.png"
    print(f"wrote {wrote} in {out}/ ({time.perf_counter() - t0:.1f} s)")
    if not args.no_render:
        _render(sc, out, args.spp)
        if not args.no_production:
            production(out, args.production_spp)
    return 0


def production(out, spp, resolution=None, pass_spp=8):
    """The production frame: the fur bunny on its body on a floor under a sky and a sun
    (``fur_bunny_lit.toml``), rendered by the volumetric path tracer in passes."""
    from ..scene import example_scene
    try:
        from ..mitsuba.reference import Reference, run_passes
    except ImportError as e:
        print(f"skipped the production frame: {extras.missing('it', e)}")
        return None
    sc = load(example_scene("fur_bunny_lit"))
    if resolution:
        sc = sc.with_camera(resolution=tuple(resolution))
    t = time.perf_counter()
    ref = Reference(sc)
    setup = time.perf_counter() - t
    res = run_passes(ref, os.path.join(out, "production.exr"), spp, pass_spp, 0,
                     {"scene_hash": sc.content_hash(), "method": ref.method}, quiet=True,
                     png=os.path.join(out, "production.png"))
    print(f"production frame ({sc.name}, {ref.method} kernel {ref.kernel}, {spp} spp, "
          f"{sc.camera.width}x{sc.camera.height}): setup {setup:.1f} s, render "
          f"{res['seconds']:.1f} s -> {out}/production.png")
    return res["image"]


def _render(sc, out, spp):
    """The realtime frame (sorted EWA splatting, GPU impulses) and the exact Mitsuba reference
    of the scene's camera, with their difference: what the approximation costs, in one look."""
    import statistics
    try:
        from realtime.renderer import Renderer as Realtime
    except ImportError as e:
        print(f"skipped the realtime frame: {extras.missing('it', e)}")
        Realtime = None
    frame = None
    if Realtime is not None:
        r = Realtime(sc.noise(), sc.camera, sc.background, shot=sc)
        r.render("sorted")                                   # warm-up: compile, generate
        times = []
        for _ in range(3):
            t = time.perf_counter()
            frame = r.render("sorted")
            times.append(time.perf_counter() - t)
        r.release()
        imageio.write_exr(os.path.join(out, "realtime.exr"), frame)
        imageio.write_png(os.path.join(out, "realtime.png"), frame)
        print(f"realtime (sorted EWA splatting): {1e3 * statistics.median(times):.0f} ms per "
              f"frame (median of 3, this machine's OpenGL) -> {out}/realtime.png")
    try:
        from ..mitsuba.reference import Reference
    except ImportError as e:
        print(f"skipped the reference: {extras.missing('it', e)}")
        return
    ref = Reference(sc)             # the scene file at its defaults: as the frame
    t = time.perf_counter()
    img = ref.render(spp, seed=0)
    secs = time.perf_counter() - t
    imageio.write_exr(os.path.join(out, "reference.exr"), img,
                      {"spp": spp, "seed": 0, "scene_hash": sc.content_hash(),
                       "method": ref.method})
    imageio.write_png(os.path.join(out, "reference.png"), img)
    print(f"reference ({ref.method}, {spp} spp): {secs:.1f} s -> {out}/reference.png "
          f"(converge further: shellnoise reference SCENE -o ref.exr --spp 1024)")
    if frame is not None:
        diff = np.abs(frame[..., :3] - img)
        imageio.write_png(os.path.join(out, "difference.png"), np.clip(4 * diff, 0, 1))
        rmse = float(np.sqrt(np.mean((frame[..., :3] - img) ** 2)))
        print(f"realtime vs reference: RMSE {rmse:.4f} (linear radiance) -> "
              f"{out}/difference.png (x4)")
