"""``shellnoise bench realtime``: ms per frame of every realtime method, printed (not a test).

For each scene (default: the fur bunny and the grass) and kernel count (default 10k, 100k,
1M), the scene is rescaled to that count: cell size, kernel offsets and scales times f, masses
times f^2 (each kernel keeps its optical depth, the coverage of the surface stays the same;
f = sqrt(native count / target)). Each frame is timed at each resolution (default 512x512 and
1280x720) for every method: wall time around ``ctx.finish()`` (llvmpipe's timer queries
omit work), median of ``--repeat`` frames after one warm-up frame (never a first frame), in
one run on one device, and the frame's counted work (``Renderer.count_work``: fragments
rasterized, Gaussian evaluations: figures that do not depend on the device). Prints ratios
against ``instancing`` and the scaling exponent b of time ~ kernels^b (least squares in
log-log over the counts).

``run_methods(renderer, ...)`` is the timing primitive the validation suite calls.
"""
from __future__ import annotations

import copy
import json
import os
import platform
import statistics
import sys
import time

import numpy as np

from .renderer import METHOD_KNOBS, METHODS

DEFAULT_SCENES = ("fur_bunny", "grass")


def run_methods(renderer, methods=METHODS, repeat: int = 3, warmup: int = 1, knobs=None,
                max_frame_s: float = 30.0, work: bool = False) -> dict:
    """Time methods on a Renderer: {method: {"median_ms", "runs_ms", "warmup_ms", "stats",
    "image"}} (and "work": ``Renderer.count_work``'s counts when ``work``).

    Wall milliseconds per frame (render() including readback), median of ``repeat`` frames
    after ``warmup`` frames (at least one: a first frame, with its shader compilation and
    first-use costs, is never timed); a method whose first timed frame exceeds
    ``max_frame_s`` is timed on that one frame. ``knobs``: {method: {knob: value}}.
    """
    out = {}
    for m in methods:
        k = (knobs or {}).get(m, {})
        warm = [_frame_ms(renderer, m, k)[1] for _ in range(max(1, int(warmup)))]
        img, dt = _frame_ms(renderer, m, k)
        runs = [dt]
        while len(runs) < max(1, int(repeat)) and runs[0] <= max_frame_s * 1e3:
            img, dt = _frame_ms(renderer, m, k)
            runs.append(dt)
        out[m] = {"median_ms": statistics.median(runs), "runs_ms": runs, "warmup_ms": warm,
                  "stats": renderer.last_stats, "image": img}
        if work:
            out[m]["work"] = renderer.count_work(m, **k)
    return out


def _frame_ms(renderer, method, knobs):
    t0 = time.perf_counter()
    img = renderer.render(method, **knobs)
    return img, (time.perf_counter() - t0) * 1e3


def scaled_scene(scene, f: float):
    """The scene with cells, kernels and heights times f and masses times f^2."""
    from mi_shellnoise import scene as scene_mod
    raw = copy.deepcopy(scene.raw)
    sh = raw.setdefault("shell", {})
    sh["cell_size"] = float(sh.get("cell_size", 0.05)) * f
    if "height" in sh:
        sh["height"] = [float(x) * f for x in sh["height"]]
    kernels = list(sh.get("kernel", []))
    for v in raw.get("kernels", {}).values():
        kernels += v if isinstance(v, list) else [v]
    for g in kernels:
        if "offset" in g:
            g["offset"] = [float(x) * f for x in g["offset"]]
        g["scales"] = [float(x) * f for x in g["scales"]]
        g["mass"] = float(g.get("mass", 1.0)) * f * f
    return scene_mod.from_dict(raw, scene.path)


def configure(p):
    p.add_argument("--scenes", nargs="+", default=list(DEFAULT_SCENES),
                   help="example scene names or TOML paths (default: fur_bunny grass)")
    p.add_argument("--kernels", nargs="+", type=float, default=[1e4, 1e5, 1e6],
                   help="target kernel counts (default 1e4 1e5 1e6)")
    p.add_argument("--resolutions", nargs="+", default=["512x512", "1280x720"],
                   metavar="WxH", help="frame sizes (default 512x512 1280x720)")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS),
                   help="methods to time (default: all)")
    p.add_argument("--repeat", type=int, default=3,
                   help="timed frames after the warm-up; the median is printed (default 3)")
    p.add_argument("--ns", type=int, default=0,
                   help="samples per kernel ray for the splatting methods (0: analytic)")
    p.add_argument("--max-frame-s", type=float, default=30.0, dest="max_frame_s",
                   help="a method whose first timed frame (after the warm-up frame) is "
                   "slower than this is timed on that one frame")
    p.add_argument("--json", help="also write the figures to this JSON file")


def _scene_path(name):
    if os.path.exists(name):
        return name
    from mi_shellnoise.scene import example_scene
    return example_scene(name)


def run(args) -> int:
    from mi_shellnoise import scene as scene_mod
    from . import context
    from .renderer import Renderer
    ctx = context.create()
    res = [tuple(int(v) for v in r.lower().split("x")) for r in args.resolutions]
    print(f"device: {context.device_name(ctx)}; CPU: {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores; LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS')}")
    print(f"wall ms per frame (render + readback), median of {args.repeat} after 1 warm-up "
          f"frame (never timed); ratio = method / instancing; fragments rasterized and "
          f"Gaussian evaluations counted (the device-independent work); kernel rays: "
          f"{'ns = %d' % args.ns if args.ns else 'analytic'}")
    rows = []
    for name in args.scenes:
        base = scene_mod.load(_scene_path(name))
        n0 = None
        for target in args.kernels:
            if n0 is None:
                t0 = time.perf_counter()
                r0 = Renderer(base.noise(), base.camera, base.background)
                n0 = r0.n_kernels
                r0.release()
                print(f"\n{name}: native {n0} kernels (cells + fields {time.perf_counter() - t0:.1f} s)")
            f = float(np.sqrt(n0 / target))
            sc = scaled_scene(base, f)
            t0 = time.perf_counter()
            noise = sc.noise()
            build_s = time.perf_counter() - t0
            for W, H in res:
                cam = sc.with_camera(resolution=(W, H)).camera
                r = Renderer(noise, cam, sc.background)
                knobs = {m: {"ns": args.ns} for m in args.methods
                         if "ns" in METHOD_KNOBS[m] and args.ns}
                res_m = run_methods(r, args.methods, args.repeat, 1, knobs=knobs,
                                    max_frame_s=args.max_frame_s, work=True)
                base_ms = res_m.get("instancing", {}).get("median_ms")
                print(f"{name} {r.n_kernels:>8d} kernels  {W}x{H}  (f={f:.3f}, cells {len(noise)}, "
                      f"numpy cells {build_s:.1f} s, GPU impulses {r.generate_ms:.1f} ms)")
                for m, v in res_m.items():
                    st = v["stats"]
                    ratio = v["median_ms"] / base_ms if base_ms else float("nan")
                    mem = sum(st["memory"].values()) / 2 ** 20
                    wk = v["work"]
                    print(f"    {m:10s} {v['median_ms']:10.1f} ms  x{ratio:6.2f}  "
                          f"{wk['fragments'] + wk['pixel_fragments']:>11d} fragments  "
                          f"{wk['gaussian_evaluations']:>12d} Gaussian evaluations  "
                          f"{mem:8.1f} MiB" + ("  (1 run)" if len(v["runs_ms"]) == 1 else ""))
                    rows.append({"scene": name, "kernels": r.n_kernels, "resolution": [W, H],
                                 "method": m, "median_ms": v["median_ms"], "runs_ms": v["runs_ms"],
                                 "warmup_ms": v["warmup_ms"], "ratio_vs_instancing": ratio,
                                 "fragments": st["fragments"], "work": wk,
                                 "memory_bytes": sum(st["memory"].values()),
                                 "passes": st["passes"]})
                sys.stdout.flush()
                r.release()
    print("\nscaling exponent b of time ~ kernels^b (log-log least squares over the counts)")
    for name in args.scenes:
        for W, H in res:
            parts = []
            for m in args.methods:
                pts = [(x["kernels"], x["median_ms"]) for x in rows if x["scene"] == name
                       and x["method"] == m and tuple(x["resolution"]) == (W, H)]
                if len(pts) >= 2:
                    k, t = np.log(np.array(pts, float)).T
                    parts.append(f"{m} {np.polyfit(k, t, 1)[0]:.2f}")
            print(f"  {name} {W}x{H}: " + ", ".join(parts))
    if args.json:
        from mi_shellnoise import files
        files.write_text(args.json, json.dumps({"device": context.device_name(ctx),
                                                "cores": os.cpu_count(), "rows": rows}, indent=1))
    return 0
