"""``shellnoise bench walk``: where the exact walk's time goes, on a scene's noise.

The path tracer spends about nine tenths of its time in the closed-form walk of
``mitsuba.tracer`` (docs/PRODUCTION.md): a 3D-DDA over the candidate grid whose
inner loop evaluates every candidate of every cell crossed. This command measures that walk
alone (``Tracer.depth``, the shadow-ray walk) on rays that start at random Gaussians of the
scene's noise, in two direction sets a path tracer sends from inside fur:

* ``random``: uniform directions (environment light samples, scattered paths);
* ``parallel``: one direction (a directional light's shadow rays; the scene's first
  ``directional`` light, else straight up),

each in lane order as drawn and sorted by the Morton code of the origin (what a wavefront
renderer that reorders its rays would get). Printed per set: seconds (median of
``--repeat``, the sets timed in turn), cell steps and candidates per ray, the fraction of
candidate evaluations that contribute (tau > 0 over the cell segment), and the SIMD
utilization of the candidate loop at packet widths 16, 8 and 4: lanes of a packet step
through cells together and wait for the longest candidate list of the packet, so the loop
runs sum over steps of the packet's longest list; utilization = candidates evaluated / (that
x width). Also timed: the walk with the candidate loop removed (DDA and list lookups only).
"""
from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from .. import morton

WIDTHS = (16, 8, 4)
MAX_STEPS = 2048                 # steps per ray recorded for the utilization (more: counted)


def configure(p):
    p.add_argument("scene", nargs="?", default=None,
                   help="scene TOML (default: validation/scenes/fur_bunny_lit.toml)")
    p.add_argument("--rays", type=int, default=1 << 17,
                   help="rays per direction set (default 131072)")
    p.add_argument("--repeat", type=int, default=5,
                   help="timed walks per figure; the median is printed (default 5)")
    p.add_argument("--seed", type=int, default=1,
                   help="seed of the rays' origins and directions (default 1)")


def rays(gs, shift, n, direction, seed):
    """{name: (origins, directions)} (float32 numpy, the tracer's frame): origins at random
    Gaussians' means; ``random`` and ``parallel`` directions, each unsorted and sorted."""
    rng = np.random.default_rng(seed)
    o = (gs.mean[rng.integers(0, len(gs), n)] - shift).astype(np.float32)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    par = np.tile(np.asarray(direction, np.float64) / np.linalg.norm(direction), (n, 1))
    perm = np.argsort(morton.codes(o), kind="stable")
    out = {}
    for name, dd in (("random", d), ("parallel", par)):
        out[name] = (o, dd.astype(np.float32))
        out[name + ", sorted"] = (o[perm], dd[perm].astype(np.float32))
    return out


def profile(tracer, o, d):
    """Counts of the walk of rays (o, d) to infinity (``Tracer.depth``'s walk, instrumented):
    dict of steps, candidates and contributing per ray, utilization per packet width, and the
    optical depth (equal to ``Tracer.depth``: the instrumented walk is the same walk)."""
    import drjit as dr
    import mitsuba as mi
    from ..mitsuba.gaussian import TAU_MAX
    from ..mitsuba.tracer import A_STOP
    g = tracer.grid
    n = dr.width(o.x)
    lane = dr.arange(mi.UInt32, n)
    bufs = {P: dr.zeros(mi.UInt32, ((n + P - 1) // P) * MAX_STEPS) for P in WIDTHS}
    t, t_exit, cell, t_next, t_step, step = g.dda_start(o, d, mi.Float(dr.inf))
    act = t < t_exit

    def body(act, t, cell, t_next, A, k, nc, nh):
        start, end, t_out, cell_n, t_next = g.enter(cell, t_next, t_step, step, t_exit, act)
        length = dr.select(act, end - start, 0)
        for P, buf in bufs.items():          # the packet's longest list at this step
            dr.scatter_reduce(dr.ReduceOp.Max, buf, length, (lane // P) * MAX_STEPS + k,
                              act & (k < MAX_STEPS))

        def inner(i, tau, hits):
            rg, _ = tracer._ray_gaussian(i, o, d, i < end)
            ti = rg.optical_depth(t, t_out)
            return i + 1, tau + ti, hits + dr.select(ti > 0, 1, 0)
        _, tau, nh = dr.while_loop((mi.UInt32(dr.select(act, start, end)), mi.Float(0.0), nh),
                                   lambda i, *_: i < end, inner)
        A = dr.minimum(A + dr.minimum(tau, TAU_MAX), TAU_MAX)
        nc += length
        act &= (t_out < t_exit) & (A < A_STOP) & g.in_grid(cell_n)
        return act, t_out, cell_n, t_next, A, k + 1, nc, nh
    s = dr.while_loop((act, t, cell, t_next, mi.Float(0.0), mi.UInt32(0), mi.UInt32(0),
                       mi.UInt32(0)), lambda act, *_: act, body)
    A, k, nc, nh = (np.array(v) for v in s[4:])
    cand = float(nc.sum())
    util = {}
    for P, buf in bufs.items():
        iters = float(np.array(buf, np.float64).sum())
        util[P] = cand / (iters * P) if iters > 0 else 1.0
    return dict(steps=float(k.mean()), candidates=cand / n, contributing=float(nh.sum()) / max(
        cand, 1.0), utilization=util, over=int(np.count_nonzero(k > MAX_STEPS)), depth=A)


def dda_only(tracer, o, d):
    """The walk with the candidate loop removed: DDA and list lookups; returns the candidates
    each ray's cells list (what the full walk would evaluate, up to its A_STOP)."""
    import drjit as dr
    import mitsuba as mi
    g = tracer.grid
    t, t_exit, cell, t_next, t_step, step = g.dda_start(o, d, mi.Float(dr.inf))

    def body(act, t, cell, t_next, n):
        start, end, t_out, cell_n, t_next = g.enter(cell, t_next, t_step, step, t_exit, act)
        n += dr.select(act, end - start, 0)
        act &= (t_out < t_exit) & g.in_grid(cell_n)
        return act, t_out, cell_n, t_next, n
    return dr.while_loop((t < t_exit, t, cell, t_next, mi.UInt32(0)),
                         lambda act, *_: act, body)[4]


def measure(tracer, sets, repeat):
    """Per ray set: seconds of ``Tracer.depth`` (median of ``repeat``, sets in turn), seconds
    of the DDA alone, and ``profile``'s counts."""
    import drjit as dr
    import mitsuba as mi

    def arrays(o, d):
        return (mi.Point3f(*(mi.Float(o[:, k]) for k in range(3))),
                mi.Vector3f(*(mi.Float(d[:, k]) for k in range(3))))
    dev = {name: arrays(*od) for name, od in sets.items()}

    def timed(fn, O, D):
        dr.eval(O, D)
        dr.sync_thread()
        t = time.perf_counter()
        out = fn(O, D)
        dr.eval(out)
        dr.sync_thread()
        return time.perf_counter() - t, out
    walk = lambda O, D: tracer.depth(O, D, mi.Float(dr.inf))      # noqa: E731
    dda = lambda O, D: dda_only(tracer, O, D)                      # noqa: E731
    for O, D in dev.values():                   # compile before timing
        timed(walk, O, D)
        timed(dda, O, D)
    ts = {name: ([], []) for name in dev}
    for _ in range(repeat):
        for name, (O, D) in dev.items():
            ts[name][0].append(timed(walk, O, D)[0])
            ts[name][1].append(timed(dda, O, D)[0])
    out = {}
    for name, (O, D) in dev.items():
        prof = profile(tracer, O, D)
        A = np.array(timed(walk, O, D)[1])
        if not np.allclose(prof["depth"], A, rtol=1e-5, atol=1e-6):
            raise RuntimeError("bench walk: the instrumented walk disagrees with Tracer.depth")
        out[name] = dict(seconds=statistics.median(ts[name][0]),
                         dda_seconds=statistics.median(ts[name][1]), **prof)
    return out


def run(args):
    import mitsuba as mi
    from .. import mitsuba as smi        # libLLVM before the LLVM backend starts
    if mi.variant() is None:
        mi.set_variant("llvm_ad_rgb")
    smi.register()
    import drjit as dr
    from ..commands.bench_production import _cpu_name, _scene_path
    from ..mitsuba.data import build_tracer
    from ..mitsuba.reference import centred
    from ..scene import load
    if args.rays < 1 or args.repeat < 1:
        print("bench walk: --rays and --repeat must be >= 1", file=sys.stderr)
        return 2
    path = _scene_path(args.scene)
    sc = load(path)
    gs = sc.noise().gaussians()
    if len(gs) == 0:
        print(f"{path}: the scene's noise is empty: nothing to walk", file=sys.stderr)
        return 2
    local, shift = centred(gs)
    t = time.perf_counter()
    tracer = build_tracer(local)
    setup = time.perf_counter() - t
    sun = next((L.direction for L in sc.lights if L.type == "directional"), None)
    direction = -np.asarray(sun, np.float64) if sun is not None else np.array([0.0, 1.0, 0.0])
    print(f"device: {_cpu_name()}, Mitsuba {mi.__version__} {mi.variant()} (Dr.Jit "
          f"{dr.__version__}); scene {sc.name}: {len(gs):,} Gaussians, grid "
          f"{tracer.grid.stats()['entries']:,} entries, cell {tracer.grid.cell:.4g}, built in "
          f"{setup:.1f} s; {args.rays:,} rays from random Gaussians, median of {args.repeat}")
    res = measure(tracer, rays(gs, shift, args.rays, direction, args.seed), args.repeat)
    base = res["random"]["seconds"]
    print("| rays | s | vs random | DDA only | steps/ray | candidates/ray | contributing | "
          "SIMD use at 16 / 8 / 4 lanes |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in res.items():
        u = " / ".join(f"{r['utilization'][P]:.2f}" for P in WIDTHS)
        print(f"| {name} | {r['seconds']:.3f} | {r['seconds'] / base:.2f} | "
              f"{r['dda_seconds']:.3f} | {r['steps']:.1f} | {r['candidates']:.1f} | "
              f"{r['contributing']:.2f} | {u} |")
        if r["over"]:
            print(f"  ({r['over']} rays walked more than {MAX_STEPS} steps: their later steps "
                  "are left out of the utilization)")
    return 0
