"""``shellnoise bench pixel``: what pixel integration costs and buys, per scene and method.

For each case (default: the fur bunny's far view at 64x64, the grass's far and grazing views at
96x96) and realtime splatting method, every variant is rendered and compared with the
converged, box-filtered Mitsuba reference (the suite's reference cache): relative RMSE
(rms(image - reference) / rms(reference), linear radiance), mean FLIP, and wall ms per frame.
Variants (``--variants``; ``xN`` = ``supersample`` N, box-downsampled):

    old        the previous default: pixel-centre ray, optical depth filtered by 0.3 px^2
               (instancing: its 1-sigma shapes)
    old x2/x4  the same supersampled 2x2 / 4x4 (what brute force buys)
    box        the pixel footprint (``footprint="box"``, the code default): each kernel's
               box-filtered opacity integral and spread kept (the moment-matched Gaussian
               filter), the box's own shape below 0.7 px
    gauss      the moment-matched Gaussian filter alone (``footprint="gauss"``)
               (every footprint variant names its footprint: a measured default, e.g.
               sorted's, must not change what a column means)
    box x2/x4/x8   the footprint supersampled (x8: the error left once pixel integration is
               taken out)
    box msaa   sorted only: the footprint on 4x MSAA samples with sub-pixel coverage masks
               (kernels that overlap in a pixel share or miss samples as they overlap)
    point      no filter at all (pixel-centre point samples)

Timing is side by side: the variants of a (case, method) are rendered in turn, round after
round (``--repeat`` rounds after one warm-up round), so that a drift of the machine's speed
moves them together; the table gives each variant's median ms and the median over rounds of its
ratio to ``old`` in the same round. Prints the device; ``--json`` keeps every figure.
"""
from __future__ import annotations

import json
import os
import platform
import statistics
import time

import numpy as np

VARIANTS = {
    "old": {"lowpass": 0.3, "footprint": "depth"},
    "old x2": {"lowpass": 0.3, "footprint": "depth", "supersample": 2},
    "old x4": {"lowpass": 0.3, "footprint": "depth", "supersample": 4},
    "box": {"footprint": "box"},
    "gauss": {"footprint": "gauss"},
    "box x2": {"footprint": "box", "supersample": 2},
    "box x4": {"footprint": "box", "supersample": 4},
    "box x8": {"footprint": "box", "supersample": 8},
    "box msaa": {"footprint": "box", "msaa": 4},
    "point": {"lowpass": 0.0},
}
ONLY = {"box msaa": ("sorted",)}      # variants a method lacks are left out ("-")
OLD_INSTANCING = {"radius": 1.0}       # instancing's old default shape: 1-sigma, whatever the mass


def knobs_of(method: str, variant: str) -> dict:
    k = dict(VARIANTS[variant])
    if method == "instancing" and variant.startswith("old"):
        k.update(OLD_INSTANCING)
    return k
DEFAULT_VARIANTS = ("old", "old x2", "old x4", "box", "gauss", "box x2", "box msaa", "box x4")
DEFAULT_CASES = ("fur_bunny:far:64", "grass:far:96", "grass:grazing:96")
# the methods with a pixel footprint (realtime.renderer.METHOD_KNOBS), sorted first: the order
# of the tables
SPLAT_METHODS = ("sorted", "oit", "hybrid", "instancing", "raymarch")


def configure(p):
    p.add_argument("--cases", nargs="+", default=list(DEFAULT_CASES),
                   help="SCENE:VIEW:SIZE (example scene name or TOML path; view far, close, "
                        "grazing; square size in px), default " + " ".join(DEFAULT_CASES))
    p.add_argument("--methods", nargs="+", choices=SPLAT_METHODS, default=list(SPLAT_METHODS),
                   help="splatting methods to compare (default: all)")
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(DEFAULT_VARIANTS),
                   help="pixel-integration variants (see the description; default: "
                   + " ".join(DEFAULT_VARIANTS) + ")")
    p.add_argument("--repeat", type=int, default=3, help="timed rounds (after one warm-up)")
    p.add_argument("--ref-spp", type=int, default=4096, dest="ref_spp",
                   help="samples per pixel of the Mitsuba reference (cached; default 4096)")
    p.add_argument("--cache", default=None, help="reference cache (default: the suite's)")
    p.add_argument("--json", help="also write every figure to this JSON file")


def parse_case(spec: str):
    from mi_shellnoise.scene import SceneError, example_scene
    from .cases import scene_cases
    parts = spec.split(":")
    if len(parts) != 3 or not parts[2].isdigit() or int(parts[2]) < 1:
        raise SceneError(f"--cases: expected SCENE:VIEW:SIZE (e.g. grass:far:96), got {spec!r}")
    name, view, size = parts[0], parts[1], int(parts[2])
    path = name if os.path.exists(name) else example_scene(name)
    if not os.path.exists(path):
        raise SceneError(f"--cases: {name!r} is neither a scene file nor an example scene")
    return scene_cases(path, [view], (size, size))[0]


def rel_rmse(ref, img) -> float:
    ref = np.asarray(ref, np.float64)
    return float(np.sqrt(np.mean((np.asarray(img, np.float64) - ref) ** 2) / np.mean(ref ** 2)))


def measure(case, ref_img, methods, variants, repeat):
    """{method: {variant: {"rel_rmse", "flip", "ms", "ratio", "runs_ms"}}} for one case."""
    from realtime.renderer import Renderer
    from . import metrics
    r = Renderer(case.gaussians(), case.camera, case.background)
    out = {}
    try:
        for m in methods:
            mine = [v for v in variants if m in ONLY.get(v, (m,))]
            times = {v: [] for v in mine}
            imgs = {}
            for k in range(repeat + 1):                  # round 0: warm-up (compiles, targets)
                for v in mine:
                    t = time.perf_counter()
                    img = r.render(m, **knobs_of(m, v))
                    dt = (time.perf_counter() - t) * 1e3
                    imgs[v] = img[..., :3]
                    if k:
                        times[v].append(dt)
            res = {}
            for v in mine:
                ratio = (statistics.median(a / b for a, b in zip(times[v], times["old"]))
                         if "old" in times else float("nan"))
                res[v] = {"rel_rmse": rel_rmse(ref_img, imgs[v]),
                          "flip": float(metrics.flip(ref_img, np.clip(imgs[v], 0, None))),
                          "ms": statistics.median(times[v]), "ratio": ratio,
                          "runs_ms": times[v]}
            out[m] = res
    finally:
        r.release()
    return out


def run(args) -> int:
    from realtime import context
    from .cli import default_cache
    from .methods import MitsubaMethod
    from .refcache import RefCache
    if args.repeat < 1 or args.ref_spp < 2:
        from mi_shellnoise.scene import SceneError
        raise SceneError("--repeat must be >= 1 and --ref-spp >= 2")
    cases = [parse_case(c) for c in args.cases]
    ctx = context.create()
    ref_m = MitsubaMethod("mitsuba_ea", "ea")
    why = ref_m.missing()
    if why:
        print(f"bench pixel: the Mitsuba reference is not available here ({why})")
        return 2
    cache = RefCache(args.cache or default_cache())
    print(f"device: {context.device_name(ctx)}; CPU: {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f}")
    print(f"error: relative RMSE against Mitsuba shellnoise_ea, box pixel filter, {args.ref_spp} "
          f"spp; ms: wall per frame (render + readback), median of {args.repeat} rounds; "
          f"ratio: per-round ms / the 'old' variant's")
    rows = []
    for case in cases:
        t = time.perf_counter()
        ref = cache.get(case, ref_m, args.ref_spp)
        noise = ref.noise_rmse / float(np.sqrt(np.mean(ref.image.astype(np.float64) ** 2)))
        print(f"\n{case.name} {case.camera.width}x{case.camera.height}: {len(case.gaussians())} "
              f"Gaussians; reference {ref.spp} spp (noise {100 * noise:.2f} % relative"
              f"{', cached' if ref.cached else f', {time.perf_counter() - t:.0f} s'})")
        res = measure(case, ref.image, args.methods, args.variants, args.repeat)
        w = max(len(v) for v in args.variants)
        print(f"  {'method':10s} " + "  ".join(f"{v:>{max(w, 16)}s}" for v in args.variants))
        for m, per in res.items():
            cells = [f"{100 * per[v]['rel_rmse']:5.1f} % {per[v]['ms']:6.0f} ms x{per[v]['ratio']:.2f}"
                     if v in per else "-" for v in args.variants]
            print(f"  {m:10s} " + "  ".join(f"{c:>{max(w, 16)}s}" for c in cells))
            for v, x in per.items():
                rows.append({"case": case.name, "resolution": list(case.camera.resolution),
                             "method": m, "variant": v, "knobs": knobs_of(m, v), **x})
        print("  FLIP: " + "; ".join(f"{m} " + " ".join(f"{per[v]['flip']:.3f}" if v in per else "-"
                                                    for v in args.variants)
                                     for m, per in res.items()))
    if args.json:
        from mi_shellnoise import files
        files.write_text(args.json, json.dumps({"device": context.device_name(ctx),
                                                "cores": os.cpu_count(), "rows": rows}, indent=1))
    return 0
