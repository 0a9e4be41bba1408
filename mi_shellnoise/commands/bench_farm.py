"""``shellnoise bench farm [SCENE]``: the same reference on one process and on local Ray clusters
of 1, 2, ... workers (``--workers``), with the costs that project it to N machines.

For each worker count a local cluster of that many CPUs is started (its start and the workers'
first pass, which imports Mitsuba and builds the tracer, are timed apart as the fixed cost);
then ``--repeat`` renders of the same passes are timed (the median is printed), each task on
one Dr.Jit thread. Printed: the median wall time, the ratio to one worker, the mean render time
of one pass inside its task (t_p), the overhead per task o = (wall * workers - sum of the
tasks' render times) / passes (scheduling, transfer, the driver's merge and EXR writes, idle
workers at the end), and the driver's own time per pass (d, serial). The projection to M
machines of w workers each, for P passes:

    T(M) = S + max(ceil(P / (M w)) (t_p + o), P d)

S being the fixed cost (cluster connect, worker start, tracer build), paid once per run.
The one-process baseline (``shellnoise reference``'s loop, Dr.Jit on every core) is timed the
same way.
"""
from __future__ import annotations

import math
import os
import platform
import statistics
import tempfile
import time


def configure(p):
    p.add_argument("scene", nargs="?", default=None, help="scene TOML (default: the grass)")
    p.add_argument("--resolution", type=int, nargs=2, default=(128, 128), metavar=("W", "H"))
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--pass-spp", type=int, default=4)
    p.add_argument("--workers", type=int, nargs="*", default=[1, 2])
    p.add_argument("--repeat", type=int, default=3)


def _farm_run(f, sc, method, out, spp, pass_spp):
    from ..mitsuba.reference import header_of
    from ..mitsuba.reference_farm import run_farm_passes
    hdr = header_of(sc, method, 0, pass_spp, sc.camera)
    t = time.perf_counter()
    res = run_farm_passes(f, sc, method, "llvm_ad_rgb", out, spp, pass_spp, 0, hdr, quiet=True)
    return time.perf_counter() - t, res


def run(args):
    from .. import farm, scene as scene_mod
    from ..mitsuba.reference import Renderer, choose_method, merge_pass, pass_seed, plan_passes
    farm.ray_module()
    path = args.scene or scene_mod.example_scene("grass")
    sc = scene_mod.load(path).with_camera(resolution=tuple(args.resolution))
    method = choose_method(sc, "auto")
    plan = plan_passes(args.spp, args.pass_spp)
    P = len(plan)
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    print(f"device: {cpu}, {os.cpu_count()} cores, Mitsuba llvm_ad_rgb (Dr.Jit LLVM); load "
          f"average {os.getloadavg()[0]:.1f}")
    print(f"scene {sc.name} {sc.camera.width}x{sc.camera.height}, method {method}, "
          f"{args.spp} spp in {P} passes of {args.pass_spp}; median of {args.repeat}")
    tmp = tempfile.mkdtemp(prefix="shellnoise-bench-farm-")
    out = os.path.join(tmp, "r.exr")
    # one process: the loop of `shellnoise reference`, Dr.Jit on every core
    r = Renderer(sc, method)
    r.render(plan[0][1], pass_seed(0, 0))                     # compile
    walls = []
    for _ in range(max(1, args.repeat)):
        t = time.perf_counter()
        mean, done = None, 0
        for k, n in plan:
            mean = merge_pass(mean, done, r.render(n, pass_seed(0, k)), n)
            done += n
        walls.append(time.perf_counter() - t)
    base = statistics.median(walls)
    print(f"one process ({os.cpu_count()} threads): {base:.2f} s")
    rows, one = [], None
    import ray
    for w in args.workers:
        t = time.perf_counter()
        ray.init(address="local", num_cpus=int(w), include_dashboard=False, log_to_driver=False,
                 logging_level="ERROR")
        f = farm.Farm(ray, 1)
        connect = time.perf_counter() - t
        first, _ = _farm_run(f, sc, method, out, args.spp, args.pass_spp)   # start + build
        walls, tp, over, drv = [], [], [], []
        for _ in range(max(1, args.repeat)):
            # the key changes with the seed only through the header: the tracer stays cached
            wall, res = _farm_run(f, sc, method, out, args.spp, args.pass_spp)
            walls.append(wall)
            tp.append(res["seconds"] / P)
            over.append((wall * w - res["seconds"]) / P)
            drv.append(res.get("driver_s", 0.0) / P)
        ray.shutdown()
        wall = statistics.median(walls)
        one = one or wall
        S = connect + first - wall
        rows.append((w, wall, one / wall, statistics.median(tp), statistics.median(over),
                     statistics.median(drv), S))
        print(f"{w} worker(s): {wall:.2f} s (x{one / wall:.2f} vs 1 worker, x{base / wall:.2f} "
              f"vs one process); t_p {rows[-1][3] * 1e3:.0f} ms, o {rows[-1][4] * 1e3:.0f} ms "
              f"per task, d {rows[-1][5] * 1e3:.1f} ms per pass; fixed cost S {S:.1f} s "
              f"(connect {connect:.1f} s)")
    w, wall, _, t_p, o, d, S = rows[-1]
    print("projection T(M) = S + max(ceil(P / (M w)) (t_p + o), P d), "
          f"w = {w}, P = {P}:")
    for M in (1, 2, 4, 8, 16, 32):
        T = S + max(math.ceil(P / (M * w)) * (t_p + o), P * d)
        print(f"  M = {M:2d}: {T:.1f} s")
    return 0
