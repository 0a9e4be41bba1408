"""``shellnoise bench farm [SCENE]``: the same reference on one process and on local Ray clusters
of 1, 2, ... workers (``--workers``), with the costs that project it to N machines.

One local cluster of max(``--workers``) CPUs is started; w workers means at most w tasks in
flight at once, each on one CPU and one Dr.Jit thread. The cluster's start and each
configuration's first render (workers start, import Mitsuba, build the tracer) are timed apart
as the fixed cost; then ``--repeat`` rounds render the same passes with every worker count in
turn (1 2 1 2 ...: drift of the machine's speed hits both) and the ratios are taken pair by
pair (median printed). Printed: the median wall time, the ratio to one worker, the mean render time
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
import shutil
import statistics
import tempfile
import time


def configure(p):
    p.add_argument("scene", nargs="?", default=None, help="scene TOML (default: the grass)")
    p.add_argument("--resolution", type=int, nargs=2, default=(128, 128), metavar=("W", "H"),
                   help="image width and height in pixels (default 128 128)")
    p.add_argument("--spp", type=int, default=64, help="samples per pixel of the render "
                   "(default 64)")
    p.add_argument("--pass-spp", type=int, default=4,
                   help="samples per pass, the unit of work of a task (default 4)")
    p.add_argument("--workers", type=int, nargs="*", default=[1, 2], metavar="W",
                   help="worker counts to compare (default 1 2)")
    p.add_argument("--repeat", type=int, default=3,
                   help="rounds over the worker counts; the median is printed (default 3)")


def _farm_run(f, sc, method, out, spp, pass_spp):
    from ..mitsuba.reference import header_of
    from ..mitsuba.reference_farm import run_farm_passes
    hdr = header_of(sc, method, 0, pass_spp, sc.camera)
    t = time.perf_counter()
    res = run_farm_passes(f, sc, method, "llvm_ad_rgb", out, spp, pass_spp, 0, hdr, quiet=True)
    return time.perf_counter() - t, res


def run(args):
    from .. import farm, scene as scene_mod
    from ..mitsuba.reference import Reference, choose_method, merge_pass, pass_seed, plan_passes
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
    r = Reference(sc, method)
    r.render(plan[0][1], pass_seed(0, 0))                     # compile

    def one_process():
        t = time.perf_counter()
        mean, done = None, 0
        for k, n in plan:
            mean = merge_pass(mean, done, r.render(n, pass_seed(0, k)), n)
            done += n
        return time.perf_counter() - t

    import ray
    C = max(args.workers)
    os.environ.setdefault("RAY_worker_niceness", "0")     # as `--farm` starts local clusters
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    t = time.perf_counter()
    farm.check_ray(ray)
    with farm.local_only():                 # a local cluster on loopback, as --farm starts
        ray.init(address="local", num_cpus=C, include_dashboard=False, log_to_driver=False,
                 logging_level="ERROR")
    connect = time.perf_counter() - t
    farms, first = {}, {}
    for w in args.workers:
        # w workers busy at once (at most w tasks in flight), one CPU and Dr.Jit thread each
        farms[w] = farm.Farm(ray, 1)
        farms[w].max_in_flight = w
        first[w] = _farm_run(farms[w], sc, method, out, args.spp, args.pass_spp)[0]
    walls = {w: [] for w in args.workers}
    tp, over, drv = ({w: [] for w in args.workers} for _ in range(3))
    base_walls = []
    for _ in range(max(1, args.repeat)):        # interleaved: 1 2 1 2 ... (drift hits both)
        base_walls.append(one_process())
        for w in args.workers:
            wall, res = _farm_run(farms[w], sc, method, out, args.spp, args.pass_spp)
            walls[w].append(wall)
            tp[w].append(res["seconds"] / P)
            over[w].append((wall * w - res["seconds"]) / P)
            drv[w].append(res["driver_s"] / P)
    workers_seen = {w: len(farms[w].workers) for w in args.workers}   # processes that served
    ray.shutdown()
    w0 = args.workers[0]
    base = statistics.median(base_walls)
    print(f"one process ({os.cpu_count()} Dr.Jit threads): {base:.2f} s")
    rows = []
    for w in args.workers:
        wall = statistics.median(walls[w])
        ratio = statistics.median([a / b for a, b in zip(walls[w0], walls[w])])  # pair by pair
        vs_one = statistics.median([a / b for a, b in zip(base_walls, walls[w])])
        S = connect + first[w] - wall
        rows.append((w, wall, ratio, statistics.median(tp[w]), statistics.median(over[w]),
                     statistics.median(drv[w]), S))
        print(f"{w} worker(s) ({workers_seen[w]} processes): {wall:.2f} s, x{ratio:.2f} vs {w0} "
              f"(pair by pair), x{vs_one:.2f} vs one process; t_p {rows[-1][3] * 1e3:.0f} "
              f"ms, o {rows[-1][4] * 1e3:.0f} ms per task, d {rows[-1][5] * 1e3:.1f} ms per "
              f"pass; fixed cost S {S:.1f} s (connect {connect:.1f} s, first render "
              f"{first[w]:.1f} s)")
    w, wall, _, t_p, o, d, S = rows[-1]
    print("projection T(M) = S + max(ceil(P / (M w)) (t_p + o), P d), "
          f"w = {w}, P = {P}:")
    for M in (1, 2, 4, 8, 16, 32):
        T = S + max(math.ceil(P / (M * w)) * (t_p + o), P * d)
        print(f"  M = {M:2d}: {T:.1f} s")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0
