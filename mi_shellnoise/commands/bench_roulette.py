"""``shellnoise bench roulette``: efficiency of ``shellnoise_path``'s ``rr_transmittance``
values on a scene (default: the production shot at 128x128).

Efficiency = 1 / (seconds per spp x variance per spp): the lowest error at equal time. All
values run in one process, alternated round by round (the order reversed every other round)
so a shared machine's drift hits them alike; each round renders ``--spp`` spp per value with
the round's seed (common random numbers: the values' variance ratios are then much tighter
than the variances). Seconds per spp: the median over rounds of each value's time over the
first value's time in the same round. Variance per spp: the per-pixel variance across the
rounds' renders times ``--spp``, mean over pixels and channels (unbiased estimators all:
the mean image is the same within noise, printed as a check)."""
from __future__ import annotations

import statistics
import sys
import time

import numpy as np


def configure(p):
    p.add_argument("scene", nargs="?", default=None,
                   help="scene TOML (default: validation/scenes/fur_bunny_lit.toml)")
    p.add_argument("--values", type=float, nargs="+", default=[0.1, 0.25, 0.5, 0.75],
                   help="rr_transmittance values; efficiency relative to the first")
    p.add_argument("--resolution", type=int, default=128, metavar="N",
                   help="square image side in pixels (default 128)")
    p.add_argument("--rounds", type=int, default=10,
                   help="rounds, each rendering every value once (default 10)")
    p.add_argument("--spp", type=int, default=32, help="spp of each timed render (large "
                   "enough that the per-render overhead is small)")
    p.add_argument("--seed", type=int, default=100, help="seed of the first round")


def measure(sc, values, rounds, spp, seed):
    """Per value: s_per_spp, time_ratio, var_per_spp, var_ratio, efficiency (relative to the
    first value), mean."""
    import mitsuba as mi
    from ..mitsuba.reference import Reference
    r = Reference(sc, "path")
    md = int(sc.render.get("max_depth", -1))
    bg = mi.ScalarColor3f([float(v) for v in sc.background])
    integ = [mi.load_dict({"type": "shellnoise_path", "max_depth": md, "background": bg,
                           "rr_transmittance": float(v)}) for v in values]

    def render(k, s, sd):
        return np.array(mi.render(r.mi_scene, integrator=integ[k], spp=s, seed=sd),
                        np.float64)[..., :3]
    for k in range(len(values)):                   # compile each kernel before timing
        render(k, 1, 1)
    ts = [[] for _ in values]
    imgs = [[] for _ in values]
    for i in range(rounds):
        order = range(len(values)) if i % 2 == 0 else reversed(range(len(values)))
        for k in order:
            t = time.perf_counter()
            img = render(k, spp, seed + i)
            ts[k].append((time.perf_counter() - t) / spp)
            imgs[k].append(img)
    out = []
    for k, v in enumerate(values):
        a = np.stack(imgs[k])
        if not np.all(np.isfinite(a)):
            raise RuntimeError(f"bench roulette: non-finite pixels at rr_transmittance {v}")
        out.append(dict(value=float(v), s_per_spp=statistics.median(ts[k]),
                        time_ratio=statistics.median(x / y for x, y in zip(ts[k], ts[0])),
                        var_per_spp=float(a.var(axis=0, ddof=1).mean() * spp),
                        mean=float(a.mean())))
    for o in out:
        o["var_ratio"] = o["var_per_spp"] / out[0]["var_per_spp"]
        o["efficiency"] = 1.0 / (o["time_ratio"] * o["var_ratio"])
    return out


def run(args):
    import mitsuba as mi
    from .. import mitsuba as smi        # libLLVM before the LLVM backend starts
    if mi.variant() is None:
        mi.set_variant("llvm_ad_rgb")
    smi.register()
    import drjit as dr
    from ..commands.bench_production import _cpu_name, _scene_path
    from ..scene import load
    if args.rounds < 2 or args.spp < 1 or not args.values:
        print("bench roulette: --rounds must be >= 2, --spp >= 1, --values non-empty",
              file=sys.stderr)
        return 2
    path = _scene_path(args.scene)
    sc = load(path).with_camera(resolution=(args.resolution, args.resolution))
    print(f"device: {_cpu_name()}, Mitsuba {mi.__version__} {mi.variant()} (Dr.Jit "
          f"{dr.__version__}); scene {sc.name} ({path}) at {args.resolution}x{args.resolution}"
          f", max_depth {sc.render.get('max_depth', -1)}; {args.rounds} rounds of {args.spp} "
          f"spp per value, seeds from {args.seed}", flush=True)
    rows = measure(sc, args.values, args.rounds, args.spp, args.seed)
    print(f"| rr_transmittance | s per spp | vs {rows[0]['value']:g} | variance per spp | "
          f"vs {rows[0]['value']:g} | efficiency vs {rows[0]['value']:g} | image mean |")
    print("|---|---|---|---|---|---|---|")
    for o in rows:
        print(f"| {o['value']:g} | {o['s_per_spp']:.4f} | {o['time_ratio']:.3f} | "
              f"{o['var_per_spp']:.5g} | {o['var_ratio']:.4f} | {o['efficiency']:.3f} | "
              f"{o['mean']:.5f} |")
    return 0
