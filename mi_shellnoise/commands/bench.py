"""``shellnoise bench {model,realtime,reference,production,roulette,walk,farm,pixel}``: commands
that print figures (never tests).

``model`` times the numpy specification on a scene (default: the fur bunny): building the
cells and baking the fields, generating the impulses and expanding them to Gaussians, median of
``--repeat`` runs, with the memory of the definition versus the explicit list.
``realtime``, ``reference``, ``production``, ``roulette``, ``walk``, ``farm`` and ``pixel`` are defined
by ``realtime.bench``, ``mi_shellnoise.commands.bench_reference``,
``mi_shellnoise.commands.bench_production``, ``mi_shellnoise.commands.bench_roulette``
(``shellnoise_path``'s ``rr_transmittance``: efficiency), ``mi_shellnoise.commands.bench_walk``
(where the exact walk's time goes), ``mi_shellnoise.commands.bench_farm``
and ``validation.pixel`` (pixel integration: error against the reference and cost per variant).
"""
from __future__ import annotations

import importlib
import platform
import statistics
import sys
import time

TARGETS = {"realtime": "realtime.bench", "reference": "mi_shellnoise.commands.bench_reference",
           "production": "mi_shellnoise.commands.bench_production",
           "roulette": "mi_shellnoise.commands.bench_roulette",
           "walk": "mi_shellnoise.commands.bench_walk",
           "farm": "mi_shellnoise.commands.bench_farm", "pixel": "validation.pixel"}

# what each target prints (its --help description)
DESCRIPTIONS = {
    "model": "time the numpy model (the specification) on a scene: cells and fields, impulses "
             "and Gaussians, and the memory of the definition against the explicit list",
    "realtime": "milliseconds per frame of every realtime method, per scene, kernel count and "
                "resolution",
    "reference": "speed, memory and convergence of the Mitsuba references (shellnoise_ea and "
                 "shellnoise_lit against Mitsuba's volprim_rf_basic, a voxel grid and the "
                 "shellnoise medium in volpath)",
    "production": "the production shot (fur_bunny_lit) against the curve baseline (Mitsuba "
                  "bsplinecurve + hair): seconds per spp, equal-time and converged images",
    "roulette": "efficiency (1 / (time x variance)) of shellnoise_path's rr_transmittance "
                "values on a scene",
    "walk": "where the exact closed-form walk's time goes, on rays from inside a scene's noise",
    "farm": "the same reference on one process and on local Ray clusters of 1, 2, ... workers, "
            "with the fixed and per-pass costs",
    "pixel": "what pixel integration costs and buys: error against the reference and ms per "
             "frame of each splatting variant",
}


def configure(p):
    sub = p.add_subparsers(dest="target", metavar="TARGET")
    sub.required = True
    m = sub.add_parser("model", help=DESCRIPTIONS["model"], description=DESCRIPTIONS["model"])
    m.add_argument("scene", nargs="?", default=None,
                   help="scene TOML or packaged scene name (default: fur_bunny)")
    m.add_argument("--repeat", type=int, default=3, help="runs timed; the median is printed "
                   "(default 3)")
    for name, mod in TARGETS.items():
        q = sub.add_parser(name, help=DESCRIPTIONS[name], description=DESCRIPTIONS[name])
        try:
            importlib.import_module(mod).configure(q)
        except ModuleNotFoundError as e:
            from .. import extras
            q.set_defaults(_missing_target=extras.missing(f"shellnoise bench {name}", e))


def run(args):
    if args.target == "model":
        return bench_model(args)
    if getattr(args, "_missing_target", None):
        print(f"error: {args._missing_target}", file=sys.stderr)
        return 2
    return importlib.import_module(TARGETS[args.target]).run(args)


def bench_model(args):
    from ..model.shell import explicit_bytes
    from ..scene import default_scene, load
    cells_t, imp_t = [], []
    for _ in range(max(1, args.repeat)):
        sc = load(args.scene) if args.scene else default_scene()
        t0 = time.perf_counter()
        sn = sc.noise()
        t1 = time.perf_counter()
        gs = sn.gaussians()
        t2 = time.perf_counter()
        cells_t.append(t1 - t0)
        imp_t.append(t2 - t1)
    n_imp = len(set(gs.impulse.tolist()))
    print(f"scene {sc.name}: {len(sn)} cells, {n_imp} impulses, {len(gs)} Gaussians")
    print(f"device: CPU, {platform.processor() or platform.machine()}, numpy float64 "
          f"(median of {len(cells_t)})")
    print(f"cells + fields: {statistics.median(cells_t):.2f} s; impulses + Gaussians: "
          f"{statistics.median(imp_t):.2f} s")
    print(f"memory: definition {sn.definition_bytes() / 1e6:.2f} MB; explicit list "
          f"{explicit_bytes(len(gs)) / 1e6:.2f} MB")
    return 0
