"""``shellnoise bench production``: the production shot against the curve baseline, one run.

Two renderers of the same shot (default ``validation/scenes/fur_bunny_lit.toml``), at each
``--resolution`` (default 256 and 512), on one device (printed first):

* ours: the scene as the project renders it (``mitsuba.reference.Reference``, method ``auto``:
  the noise defined procedurally, inside the shot's surfaces and lights);
* curves: the baseline a production user picks, the same strands exported as Mitsuba
  ``bsplinecurve`` (``shellnoise export curves``) with Mitsuba's ``hair`` BSDF of the scene's
  [material], the same surfaces, lights and camera, rendered by Mitsuba's ``path``
  (``mitsuba/curve_baseline.py``).

Peak memory: each renderer alone in its own process (``ru_maxrss``, the resident set of the
whole process, Python and Dr.Jit included), which also renders its converged image. Speed: both
renderers loaded in one process and timed in turn (ours, curves, ours, curves, ...), the ratio
taken pair by pair, so a machine whose speed drifts (a shared one) still gives a meaningful
ratio. Figures: setup seconds (building the noise's device data / parsing the curve file and
building its BVH), seconds per spp (median of ``--repeat`` renders of ``--timing-spp`` spp
after a warm-up that compiles), the marginal seconds per spp (each round also renders 4x
``--timing-spp``: (t(4k) - t(k)) / 3k, what one more sample costs) and the rest of a render's
time, t(k) - k x marginal (mostly inside the kernels: a render of 4k spp puts 4x the samples
of a pixel in each SIMD packet, whose walks are coherent, so its samples cost less), the
seconds of a render call spent outside the kernels (Dr.Jit's kernel history, one more
render), peak memory,
the bytes of the data each renders from (device
records + candidate grid versus the curves' control points; the procedural definition is
printed beside), and the error at equal time: the relative RMSE (RMSE / mean) against the
renderer's own converged render (``--converged-spp``) of what
it renders in the time the curve baseline takes for ``--budget-spp`` spp. Images (EXR and a
side-by-side PNG: ours left, curves right) go to ``--out``; converged renders and the curve
file are cached there by scene content and resolution.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

from .. import files

RENDERERS = ("ours", "curves")


def configure(p):
    p.add_argument("scene", nargs="?", default=None,
                   help="scene TOML (default: validation/scenes/fur_bunny_lit.toml)")
    p.add_argument("--resolution", type=int, nargs="+", default=[256, 512], metavar="N",
                   help="square image sides in pixels, one run each (default 256 512)")
    p.add_argument("--repeat", type=int, default=3,
                   help="timed renders of each renderer, alternated; the median is printed "
                   "(default 3)")
    p.add_argument("--timing-spp", type=int, default=4, help="spp of each timed render")
    p.add_argument("--budget-spp", type=int, default=16, help="equal time = the curve "
                   "baseline's time for this many spp")
    p.add_argument("--converged-spp", type=int, default=256,
                   help="spp of the converged images the equal-time errors are measured "
                   "against (default 256; cached in --out)")
    p.add_argument("--out", default=os.path.join("/tmp", "shellnoise-bench-production"),
                   help="images, curve file and converged-render cache")
    p.add_argument("--quick", action="store_true", help="one 64x64 pass, small spp (smoke)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--worker", choices=RENDERERS + ("pair",), help=argparse.SUPPRESS)
    p.add_argument("--worker-res", type=int, help=argparse.SUPPRESS)


def _cpu_name():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _scene_path(arg):
    from ..scene import example_scene
    return arg or example_scene("fur_bunny_lit")


def _rel(img, ref):
    return float(np.sqrt(np.mean((img - ref) ** 2)) / max(float(ref.mean()), 1e-12))


# ----------------------------------------------------------------------------- worker

def _ours(sc):
    from ..mitsuba.reference import Reference
    t = time.perf_counter()
    r = Reference(sc, "auto")
    setup = time.perf_counter() - t
    from ..mitsuba.data import memory
    holder = getattr(r, "noise", None) or r.integrator      # the scene object, else the plugin
    tracer = getattr(holder, "tracer", None)

    def data():
        """The render data (regions generated at render time: their peak so far)."""
        return int(memory(tracer)["total_bytes"]) if tracer is not None else 0
    return (lambda spp, seed: r.render(spp, seed)), setup, data, r.method


def _curves(sc, curve_file):
    import mitsuba as mi
    from ..mitsuba import curve_baseline
    t = time.perf_counter()
    scene = mi.load_dict(curve_baseline.baseline_scene(sc, curve_file, spp=1))
    setup = time.perf_counter() - t
    with open(curve_file) as f:
        points = sum(1 for ln in f if ln.strip())
    data = lambda: 16 * points          # noqa: E731 (float32 x, y, z, radius a point)

    def render(spp, seed):
        return np.array(mi.render(scene, spp=int(spp), seed=int(seed)), np.float32)[..., :3]
    return render, setup, data, "path + bsplinecurve + hair"


def _converged(render, path, spp):
    """The renderer's own converged image (cached at ``path``); seconds spent (0 if cached)."""
    from .. import imageio
    if os.path.exists(path):
        return imageio.read_exr(path)[0][..., :3].astype(np.float64), 0.0
    acc, n, k = None, 0, 0
    t = time.perf_counter()
    while n < spp:                                    # passes of <= 64 spp: bounded memory
        s = min(64, spp - n)
        img = render(s, 5000 + k).astype(np.float64) * s
        acc = img if acc is None else acc + img
        n, k = n + s, k + 1
    imageio.write_exr(path, (acc / n).astype(np.float32), {"spp": str(n)})
    return acc / n, time.perf_counter() - t


def worker(args):
    """One process: ``ours`` / ``curves`` alone (setup, peak memory, converged render), or
    ``pair``: both loaded, timed in turn (ours, curves, ours, ...: the ratio is taken pair by
    pair, so a machine whose speed drifts still gives a meaningful ratio), then the renders at
    equal time."""
    import mitsuba as mi
    import mi_shellnoise.mitsuba  # noqa: F401  (libLLVM before the LLVM backend starts)
    if mi.variant() is None:
        mi.set_variant("llvm_ad_rgb")
    mi_shellnoise.mitsuba.register()
    from .. import imageio
    from ..scene import load
    req = json.loads(sys.stdin.read())
    res = args.worker_res
    sc = load(req["scene"]).with_camera(resolution=(res, res))
    names = RENDERERS if args.worker == "pair" else (args.worker,)
    r, out, datas = {}, {}, {}
    for n in names:
        render, setup, data, method = _ours(sc) if n == "ours" else _curves(sc, req["curve_file"])
        t = time.perf_counter()
        render(req["timing_spp"] if args.worker == "pair" else 1, 999)   # compile / warm-up
        r[n] = render
        datas[n] = data
        out[n] = {"setup_s": setup, "warmup_s": time.perf_counter() - t, "method": method}
    if args.worker != "pair":
        n = args.worker
        ref, sec = _converged(r[n], req["converged_file"][n], req["converged_spp"])
        out[n].update(converged_s=sec, finite=bool(np.all(np.isfinite(ref))),
                      mean=float(ref.mean()), data_bytes=datas[n](),
                      peak_rss_bytes=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
        print("RESULT " + json.dumps(out[n]))
        return 0
    ts = {n: [] for n in names}
    tm = {n: [] for n in names}            # marginal s/spp: (t(4k) - t(k)) / 3k
    fx = {n: [] for n in names}            # per-render seconds: t(k) - k x marginal
    k = req["timing_spp"]
    for i in range(req["repeat"]):
        for n in names:
            t = time.perf_counter()
            r[n](k, 1000 + i)
            t1 = time.perf_counter() - t
            t = time.perf_counter()
            r[n](4 * k, 2000 + i)
            t4 = time.perf_counter() - t
            ts[n].append(t1 / k)
            tm[n].append((t4 - t1) / (3 * k))
            fx[n].append(t1 - k * tm[n][-1])
    # one more render each, with Dr.Jit's kernel history on (not in the timings above): the
    # part of a render call spent outside the kernels (tracing in Python, launches)
    import drjit as dr
    for n in names:
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            dr.kernel_history()
            t = time.perf_counter()
            r[n](k, 3000)
            wall = time.perf_counter() - t
            kern = sum(h.get("execution_time", 0.0) for h in dr.kernel_history()) / 1000.0
        out[n]["outside_kernels_s"] = max(wall - kern, 0.0)
    ratios = [a / b for a, b in zip(ts["ours"], ts["curves"])]
    mratios = [a / b for a, b in zip(tm["ours"], tm["curves"])]
    for n in names:
        out[n]["s_per_spp"] = statistics.median(ts[n])
        out[n]["s_per_spp_range"] = [min(ts[n]), max(ts[n])]
        out[n]["marginal_s_per_spp"] = statistics.median(tm[n])
        out[n]["per_render_s"] = statistics.median(fx[n])
    budget = out["curves"]["s_per_spp"] * req["budget_spp"]
    for n in names:
        ref = imageio.read_exr(req["converged_file"][n])[0][..., :3].astype(np.float64)
        spp = max(1, int(round(budget / out[n]["s_per_spp"])))
        t = time.perf_counter()
        img = r[n](spp, 77)
        # the converged render has noise of its own: with variance ~ 1/spp, the measured
        # error^2 is err^2 (1 + spp / converged_spp); report err
        meas = _rel(img, ref)
        out[n].update(eq_spp=spp, eq_s=time.perf_counter() - t, eq_rel_rmse_measured=meas,
                      eq_rel_rmse=meas / np.sqrt(1.0 + spp / req["converged_spp"]))
        imageio.write_exr(req["image_file"][n], img, {"spp": str(spp)})
    out["ratio"] = statistics.median(ratios)
    out["ratio_range"] = [min(ratios), max(ratios)]
    out["marginal_ratio"] = statistics.median(mratios)
    out["marginal_ratio_range"] = [min(mratios), max(mratios)]
    out["budget_s"] = budget
    print("RESULT " + json.dumps(out))
    return 0


# ----------------------------------------------------------------------------- driver

def _spawn(name, res, req):
    cmd = [sys.executable, "-m", "mi_shellnoise", "bench", "production", "--worker", name,
           "--worker-res", str(res)]
    r = subprocess.run(cmd, input=json.dumps(req), capture_output=True, text=True)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
    if r.returncode != 0 or not lines:
        raise RuntimeError(f"bench production: the {name} renderer failed at {res}x{res}: "
                           + (r.stderr.strip().splitlines() or ["no output"])[-1])
    return json.loads(lines[-1][7:])


def run(args):
    if args.worker:
        return worker(args)
    import drjit as dr
    import mitsuba as mi
    from .. import imageio
    from ..commands.export import export_curves
    from ..scene import load
    if args.quick:
        args.resolution, args.repeat, args.converged_spp, args.budget_spp = [64], 2, 16, 4
    path = _scene_path(args.scene)
    sc = load(path)
    definition = sc.noise().definition_bytes()
    os.makedirs(args.out, exist_ok=True)
    key = sc.content_hash()
    curve_file = os.path.join(args.out, f"curves-{key}.txt")
    print(f"device: {_cpu_name()}, {os.cpu_count()} CPU cores, "
          f"Mitsuba {mi.__version__} llvm_ad_rgb (Dr.Jit {dr.__version__} LLVM on CPU); "
          f"scene {sc.name} ({path})")
    if not os.path.exists(curve_file):
        t = time.perf_counter()
        info = export_curves(sc, curve_file)
        print(f"curves: {info['curves']} strands, {info['control_points']} control points "
              f"({info['bytes'] / 1e6:.0f} MB text), exported in {time.perf_counter() - t:.1f} s")
    rows = []
    from tqdm import tqdm
    bar = tqdm(total=3 * len(args.resolution), unit="run", file=sys.stderr,
               disable=args.quiet, desc="bench production")
    for res in args.resolution:
        base = dict(scene=os.path.abspath(path), curve_file=curve_file, repeat=args.repeat,
                    timing_spp=args.timing_spp, converged_spp=args.converged_spp)
        conv = {n: os.path.join(args.out, f"converged-{n}-{key}-{res}-{args.converged_spp}.exr")
                for n in RENDERERS}
        img = {n: os.path.join(args.out, f"equal-time-{n}-{res}.exr") for n in RENDERERS}
        base.update(converged_file=conv, image_file=img, budget_spp=args.budget_spp)
        single = {}
        for n in RENDERERS:                                      # memory, converged renders
            bar.set_description(f"{res}x{res}: {n} (setup, memory, {args.converged_spp} spp)")
            single[n] = _spawn(n, res, base)
            bar.update(1)
        bar.set_description(f"{res}x{res}: timing in turn ({args.repeat} pairs), equal time")
        pair = _spawn("pair", res, base)                         # timing in turn, equal time
        bar.update(1)
        for n in RENDERERS:
            single[n].update({k: v for k, v in pair[n].items() if k not in single[n]})
        rows.append((res, pair, single["ours"], single["curves"]))
        files.write_text(os.path.join(args.out, f"results-{res}.json"), json.dumps(
            {"pair": pair, "ours": single["ours"], "curves": single["curves"]}))
        bar.write(f"{res}x{res}: done (ours {single['ours']['s_per_spp']:.3f} s/spp, curves "
              f"{single['curves']['s_per_spp']:.3f})")
        a, b = (imageio.read_exr(conv[n])[0][..., :3] for n in RENDERERS)
        imageio.write_png(os.path.join(args.out, f"side-by-side-{res}.png"),
                          np.concatenate([a, b], axis=1))
    bar.close()
    _print_table(rows, args)
    cp = rows[0][3]["data_bytes"] if rows else 0
    print(f"memory: the procedural definition is {definition / 2**20:.1f} MB (cells + tables, "
          f"what a scene needs to regenerate every strand); the curves' control points "
          f"{cp / 2**20:.1f} MB ({cp / max(definition, 1):.1f}x; Embree's BVH comes on top, in "
          f"the peak RSS); ours renders from device records + candidate grid (scene data "
          f"column) built from the definition at load")
    for res, pair, _, _ in rows:
        lo, hi = pair["ratio_range"]
        mlo, mhi = pair["marginal_ratio_range"]
        print(f"{res}x{res}: ours / curves s/spp = {pair['ratio']:.2f}x (median of "
              f"{args.repeat} pairs timed in turn, range {lo:.2f} to {hi:.2f}), marginal "
              f"s/spp {pair['marginal_ratio']:.2f}x ({mlo:.2f} to {mhi:.2f})"
              + (f"; target <= 2x: {'met' if pair['ratio'] <= 2 else 'NOT met'}"
                 if res == 256 else ""))
    print(f"images: {args.out}/side-by-side-*.png (converged: ours left, curves right)")
    return 0


def _print_table(rows, args):
    print(f"\n| res | renderer | setup s | s/spp | marginal s/spp | per render s | outside "
          f"kernels s | peak RSS | render data | rel. RMSE at equal time (spp) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for res, pair, ours, cur in rows:
        for name, r in (("ours (procedural)", ours), ("curves + hair (path)", cur)):
            print(f"| {res}x{res} | {name} | {r['setup_s']:.1f} | {r['s_per_spp']:.3f} | "
                  f"{r['marginal_s_per_spp']:.3f} | {r['per_render_s']:.3f} | "
                  f"{r.get('outside_kernels_s', float('nan')):.3f} | "
                  f"{r['peak_rss_bytes'] / 2**20:.0f} MB | {r['data_bytes'] / 2**20:.1f} MB | "
                  f"{r['eq_rel_rmse']:.3f} ({r['eq_spp']}) |")
    print(f"setup: ours builds the noise's device data, curves parse the file and build the "
          f"BVH; s/spp: median of {args.repeat} renders of {args.timing_spp} spp, the two "
          f"renderers in turn in one process; marginal s/spp: (t({4 * args.timing_spp} spp) - "
          f"t({args.timing_spp} spp)) / {3 * args.timing_spp} in the same rounds, what one more "
          f"sample costs; per render: t({args.timing_spp} spp) - {args.timing_spp} x marginal "
          f"(more samples of a pixel share a SIMD packet at {4 * args.timing_spp} spp: their "
          f"walks are coherent); outside kernels: of one more {args.timing_spp}-spp render "
          f"(Dr.Jit's kernel history); equal time: the curve baseline's time for "
          f"{args.budget_spp} spp; error: relative RMSE against {args.converged_spp} spp of "
          f"each renderer itself, less that reference's own noise (measured / sqrt(1 + spp / "
          f"{args.converged_spp})); peak RSS: each renderer alone in its own process")
