"""``shellnoise bench production``: the production shot against the curve baseline, one run.

Two renderers of the same shot (default ``validation/scenes/fur_bunny_lit.toml``), at each
``--resolution`` (default 256 and 512), on one device (printed first):

* ours: the scene as the project renders it (``mitsuba.reference.Renderer``, method ``auto``:
  the noise defined procedurally, inside the shot's surfaces and lights);
* curves: the baseline a production user picks, the same strands exported as Mitsuba
  ``bsplinecurve`` (``shellnoise export curves``) with Mitsuba's ``hair`` BSDF of the scene's
  [material], the same surfaces, lights and camera, rendered by Mitsuba's ``path``
  (``mitsuba/curve_baseline.py``).

Each renderer runs in its own process (so its peak memory is its own: ``ru_maxrss``, the
resident set of the whole process, Python and Dr.Jit included), sequentially, never two at
once. Figures: setup seconds (noise generation / curve file parse + BVH), seconds per spp
(median of ``--repeat`` timed renders of ``--timing-spp`` spp after a warm-up that compiles),
peak memory, the bytes of the scene data each keeps (the procedural definition and its
device records versus the curves' control points), and the error at equal time: the relative
RMSE (RMSE / mean) against the renderer's own converged render (``--converged-spp``) of what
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

RENDERERS = ("ours", "curves")


def configure(p):
    p.add_argument("scene", nargs="?", default=None,
                   help="scene TOML (default: validation/scenes/fur_bunny_lit.toml)")
    p.add_argument("--resolution", type=int, nargs="+", default=[256, 512])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--timing-spp", type=int, default=4, help="spp of each timed render")
    p.add_argument("--budget-spp", type=int, default=16, help="equal time = the curve "
                   "baseline's time for this many spp")
    p.add_argument("--converged-spp", type=int, default=256)
    p.add_argument("--out", default=os.path.join("/tmp", "shellnoise-bench-production"),
                   help="images, curve file and converged-render cache")
    p.add_argument("--quick", action="store_true", help="one 64x64 pass, small spp (smoke)")
    p.add_argument("--worker", choices=RENDERERS, help=argparse.SUPPRESS)
    p.add_argument("--worker-res", type=int, help=argparse.SUPPRESS)


def _scene_path(arg):
    from ..scene import example_scene
    return arg or example_scene("fur_bunny_lit")


def _rel(img, ref):
    return float(np.sqrt(np.mean((img - ref) ** 2)) / max(float(ref.mean()), 1e-12))


# ----------------------------------------------------------------------------- worker

def _ours(sc):
    from ..mitsuba.reference import Renderer
    t = time.perf_counter()
    r = Renderer(sc, "auto")
    setup = time.perf_counter() - t
    tracer = getattr(r.integrator, "tracer", None)
    data = 0
    if tracer is not None:
        from ..mitsuba.data import memory
        data = int(memory(tracer)["total_bytes"])
    return (lambda spp, seed: r.render(spp, seed)), setup, data, r.method


def _curves(sc, curve_file):
    import mitsuba as mi
    from ..mitsuba import curve_baseline
    t = time.perf_counter()
    scene = mi.load_dict(curve_baseline.baseline_scene(sc, curve_file, spp=1))
    setup = time.perf_counter() - t
    with open(curve_file) as f:
        points = sum(1 for ln in f if ln.strip())
    data = 16 * points                             # float32 x, y, z, radius per control point

    def render(spp, seed):
        return np.array(mi.render(scene, spp=int(spp), seed=int(seed)), np.float32)[..., :3]
    return render, setup, data, "path + bsplinecurve + hair"


def worker(args):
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
    if args.worker == "ours":
        render, setup, data, method = _ours(sc)
    else:
        render, setup, data, method = _curves(sc, req["curve_file"])
    t = time.perf_counter()
    render(1, 999)                                        # compile / warm-up
    warm = time.perf_counter() - t
    ts = []
    for r in range(req["repeat"]):
        t = time.perf_counter()
        render(req["timing_spp"], 1000 + r)
        ts.append((time.perf_counter() - t) / req["timing_spp"])
    s_per_spp = statistics.median(ts)
    out = {"setup_s": setup, "warmup_s": warm, "s_per_spp": s_per_spp, "data_bytes": data,
           "method": method}
    conv = req["converged_file"]
    if not os.path.exists(conv):
        acc, n, k = None, 0, 0
        t = time.perf_counter()
        while n < req["converged_spp"]:                   # passes of <= 64 spp: bounded memory
            s = min(64, req["converged_spp"] - n)
            img = render(s, 5000 + k).astype(np.float64) * s
            acc = img if acc is None else acc + img
            n, k = n + s, k + 1
        imageio.write_exr(conv, (acc / n).astype(np.float32), {"spp": str(n)})
        out["converged_s"] = time.perf_counter() - t
    ref, _ = imageio.read_exr(conv)
    ref = ref[..., :3].astype(np.float64)
    budget = req.get("budget_s") or s_per_spp * req["budget_spp"]
    out["budget_s"] = budget
    spp = max(1, int(round(budget / s_per_spp)))
    t = time.perf_counter()
    img = render(spp, 77)
    out.update(eq_spp=spp, eq_s=time.perf_counter() - t, eq_rel_rmse=_rel(img, ref))
    imageio.write_exr(req["image_file"], img, {"spp": str(spp)})
    out["finite"] = bool(np.all(np.isfinite(ref)))
    out["mean"] = float(ref.mean())
    out["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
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
        args.resolution, args.repeat, args.converged_spp, args.budget_spp = [64], 1, 16, 4
    path = _scene_path(args.scene)
    sc = load(path)
    definition = sc.noise().definition_bytes()
    os.makedirs(args.out, exist_ok=True)
    key = sc.content_hash()
    curve_file = os.path.join(args.out, f"curves-{key}.txt")
    print(f"device: {platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, "
          f"Mitsuba {mi.__version__} llvm_ad_rgb (Dr.Jit {dr.__version__} LLVM on CPU); "
          f"scene {sc.name} ({path})")
    if not os.path.exists(curve_file):
        t = time.perf_counter()
        info = export_curves(sc, curve_file)
        print(f"curves: {info['curves']} strands, {info['control_points']} control points "
              f"({info['bytes'] / 1e6:.0f} MB text), exported in {time.perf_counter() - t:.1f} s")
    rows = []
    for res in args.resolution:
        base = dict(scene=os.path.abspath(path), curve_file=curve_file, repeat=args.repeat,
                    timing_spp=args.timing_spp, converged_spp=args.converged_spp)
        conv = {n: os.path.join(args.out, f"converged-{n}-{key}-{res}-{args.converged_spp}.exr")
                for n in RENDERERS}
        img = {n: os.path.join(args.out, f"equal-time-{n}-{res}.exr") for n in RENDERERS}
        cur = _spawn("curves", res, {**base, "converged_file": conv["curves"],
                                     "image_file": img["curves"], "budget_spp": args.budget_spp})
        budget = cur["budget_s"]
        ours = _spawn("ours", res, {**base, "converged_file": conv["ours"],
                                    "image_file": img["ours"], "budget_s": budget})
        rows.append((res, budget, ours, cur))
        a, b = (imageio.read_exr(conv[n])[0][..., :3] for n in RENDERERS)
        imageio.write_png(os.path.join(args.out, f"side-by-side-{res}.png"),
                          np.concatenate([a, b], axis=1))
    _print_table(rows, args)
    cp = rows[0][3]["data_bytes"] if rows else 0
    print(f"memory: the procedural definition is {definition / 2**20:.1f} MB (cells + tables, "
          f"what a scene needs to regenerate every strand); the curves' control points "
          f"{cp / 2**20:.1f} MB ({cp / max(definition, 1):.1f}x; Embree's BVH comes on top, in "
          f"the peak RSS); ours renders from device records + candidate grid (scene data "
          f"column) built from the definition at load")
    r256 = [r for r in rows if r[0] == 256]
    if r256:
        ratio = r256[0][2]["s_per_spp"] / r256[0][3]["s_per_spp"]
        print(f"target (ours <= 2x the curve baseline's s/spp at 256x256): {ratio:.2f}x, "
              f"{'met' if ratio <= 2 else 'NOT met'}")
    print(f"images: {args.out}/side-by-side-*.png (converged: ours left, curves right)")
    return 0


def _print_table(rows, args):
    print(f"\n| res | renderer | setup s | s/spp | peak RSS | render data | rel. RMSE at "
          f"equal time (spp) |")
    print("|---|---|---|---|---|---|---|")
    for res, budget, ours, cur in rows:
        for name, r in (("ours (procedural)", ours), ("curves + hair (path)", cur)):
            print(f"| {res}x{res} | {name} | {r['setup_s']:.1f} | {r['s_per_spp']:.3f} | "
                  f"{r['peak_rss_bytes'] / 2**20:.0f} MB | {r['data_bytes'] / 2**20:.1f} MB | "
                  f"{r['eq_rel_rmse']:.3f} ({r['eq_spp']}) |")
    print(f"equal time: the curve baseline's time for {args.budget_spp} spp; converged: "
          f"{args.converged_spp} spp of each renderer itself")
