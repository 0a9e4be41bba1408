"""``shellnoise validate [SUITE] -o DIR [--full] [--compare A B]``: error against converged
references versus time, with a report (DIR/report.md, report.html, results.json).

SUITE is a name in validation/suites/ (default: ``default``; ``--full`` means ``full``) or a
path to a suite TOML. ``--compare A B`` prints what got better or worse between two runs (A, B:
result directories or results.json files) and renders nothing.
"""
from __future__ import annotations

import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

from . import cases as cases_mod
from . import compare as compare_mod, defaults as defaults_mod
from . import hardcases, methods as methods_mod, report, sweep
from .refcache import RefCache


def configure(p):
    p.add_argument("suite", nargs="?", default=None, help="suite name or TOML (default: default)")
    p.add_argument("-o", "--output", help="report directory")
    p.add_argument("--full", action="store_true", help="the full suite (paper scenes, full size)")
    p.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare two runs and exit")
    p.add_argument("--cache", default=None, help="reference cache directory (default: "
                   "$SHELLNOISE_CACHE or ~/.cache/shellnoise/references)")
    p.add_argument("--only", nargs="*", default=None, help="scene names to run (default: all)")
    p.add_argument("--methods", nargs="*", default=None, help="method names to run (default: "
                   "the suite's)")
    p.add_argument("--no-hardcases", action="store_true", help="skip the hard-case suite")
    p.add_argument("--list", action="store_true", help="print the suite's cases and knob "
                   "points and exit (renders nothing)")
    p.add_argument("--write-defaults", nargs="?", const="", default=None, metavar="FILE",
                   help="write this run's knee points as the realtime defaults (default FILE: "
                   "the packaged realtime/defaults.json, which the renderers read)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    from mi_shellnoise import farm
    farm.add_arguments(p, "cases (each case's timings stay on the one worker that ran it)")


def _load_results(path) -> dict:
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    return json.loads(p.read_text())


def device_info() -> dict:
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info = {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(),
            "load_average": [round(x, 2) for x in os.getloadavg()]}   # other work on the machine
    try:
        from realtime import context
        info["gl_renderer"] = context.device_name(context.create())
    except Exception as e:
        info["gl_renderer"] = f"unavailable ({type(e).__name__}: {e})"
    try:
        import mi_shellnoise.mitsuba  # noqa: F401  (libLLVM for Dr.Jit first)
        import mitsuba as mi
        info["mitsuba_variant"] = mi.variant() or "not set"
    except Exception as e:
        info["mitsuba_variant"] = f"unavailable ({type(e).__name__})"
    return info


def versions() -> dict:
    from importlib import metadata
    out = {}
    for pkg in ("shellnoise", "numpy", "scipy", "mitsuba", "drjit", "moderngl", "flip-evaluator",
                "scikit-image", "colour-science", "matplotlib", "OpenEXR"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "missing"
    out["shellnoise source"] = source_revision()
    return out


def source_revision() -> str:
    """The git commit of the checkout these modules run from (+ "dirty" with local edits), or
    "unknown" outside a git checkout: which code a run (and its defaults table) measured."""
    import subprocess
    root = Path(__file__).resolve().parents[1]
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, text=True,
                             capture_output=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, text=True, capture_output=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (rev + (" dirty" if dirty else "")) if rev else "unknown"


def default_cache() -> str:
    return os.environ.get("SHELLNOISE_CACHE") or str(Path.home() / ".cache" / "shellnoise" /
                                                     "references")


def run_one_case(case, grid, cfg: dict, cache_dir: str, ref_name: str, reg_h, threads: int,
                 log=None) -> dict:
    """One case of the suite (``sweep.run_case``), in this process or as a farm task:
    {"result"} or {"error"}, with the log lines when ``log`` is None (a farm worker), and on a
    farm worker the device that ran every timing of the case."""
    from mi_shellnoise import farm
    from mi_shellnoise.mitsuba import set_threads
    set_threads(threads)
    lines = []
    reg = farm.get(reg_h) or methods_mod.registry()
    try:
        res = sweep.run_case(case, grid, dict(cfg, _registry=reg), RefCache(cache_dir),
                             reg[ref_name], log or lines.append)
    except Exception as e:
        return {"error": f"{type(e).__name__}: {e}", "log": lines}
    if threads:                                        # a farm worker: say which device
        res["device"] = dict(device_info(), worker=farm.worker_id())
    return {"result": res, "log": lines, "worker": farm.worker_id()}


def run_suite(suite: dict, out, cache_dir=None, only=None, method_names=None,
              hard: bool | None = None, log=print, registry=None, farm=None,
              write_defaults=None, progress: bool = False) -> dict:
    """Run a loaded suite; write the report into ``out``; returns the results dict.
    ``farm``: a ``mi_shellnoise.farm.Farm`` that runs the cases as tasks (default: here).
    ``write_defaults``: a path ("" = the packaged table) to write the run's realtime defaults
    (their knee points, ``validation.defaults``) to; always written to ``out/defaults.json``.
    ``progress``: progress bars on stderr (cases, and each case's knob points)."""
    import mi_shellnoise  # noqa: F401  (points Dr.Jit at a working libLLVM before first use)
    t0 = time.perf_counter()
    load0 = [round(x, 2) for x in os.getloadavg()]
    cfg = dict(suite.get("suite", {}))
    reg = registry or methods_mod.registry()
    wanted = dict(suite.get("methods", {}))
    suite_level = set(wanted)
    for sc in suite.get("scene", []):              # methods only some scenes sweep (mitsuba_path)
        for m in sc.get("methods") or {}:
            wanted.setdefault(m, {})
    if method_names:
        wanted = {m: wanted.get(m, {}) for m in method_names}
        suite_level = set(wanted)
    status = {}
    for name in wanted:
        m = reg.get(name)
        status[name] = {"family": m.family if m else "?",
                        "missing": (m.missing() if m else f"no adapter named {name!r}")}
    avail = {n: g for n, g in wanted.items() if not status[n]["missing"]}
    # the reference: the suite's, or its fallback
    ref = None
    for rname in (cfg.get("reference", "mitsuba_ea"), cfg.get("fallback_reference")):
        if rname and rname in reg and not reg[rname].missing():
            ref = reg[rname]
            break
    problems = []
    if ref is None:
        problems.append({"method": "reference", "error": "no reference renderer available "
                         f"({cfg.get('reference')}, {cfg.get('fallback_reference')})"})
    all_cases, scene_problems = cases_mod.suite_cases(suite)
    problems += scene_problems
    if only:
        all_cases = [c for c in all_cases if c.scene in only]
    from mi_shellnoise import farm as farm_mod
    runner = farm if farm is not None else farm_mod.Local()
    here = isinstance(runner, farm_mod.Local)
    results = {"suite": {k: v for k, v in cfg.items()}, "suite_file": suite["_path"],
               "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               "device": device_info(), "versions": versions(), "methods": status,
               "reference_renderer": ref.name if ref else None, "cases": [],
               "problems": problems}
    results["suite"].setdefault("name", Path(suite["_path"]).stem)
    # the cases: a map of run_one_case (here one after the other, or as farm tasks)
    todo = all_cases if ref is not None else []
    reg_h = runner.put(reg if here or registry is not None else None)
    step_cfg = dict(cfg, _progress=progress and here)      # a farm worker draws no bar
    work = [(case, {n: g for n, g in avail.items() if n in suite_level} if case.methods is None else
             {n: g for n, g in case.methods.items() if n in avail}, step_cfg,
             str(cache_dir or default_cache()),
             cfg.get("lit_reference", "mitsuba_path") if case.lit else ref.name, reg_h,
             runner.threads,
             log if here else None) for case in todo]
    done = {}
    from tqdm import tqdm
    for i, out_i in tqdm(runner.map(run_one_case, work), total=len(work), unit="case",
                         file=sys.stderr, disable=not progress, desc="validate"):
        for line in out_i["log"]:
            log(line)
        case = todo[i]
        case._gs = None                                   # free the Gaussians of done cases
        if "error" in out_i:
            problems.append({"scene": case.name, "error": out_i["error"]})
            log(f"[{case.name}] FAILED: {out_i['error']}")
            continue
        done[i] = out_i["result"]
    for i in sorted(done):                                # suite order, whatever finished first
        res = done[i]
        for p in res["problems"]:
            problems.append({"scene": res["name"], **p})
        results["cases"].append(res)
    if not here:
        results["farm"] = runner.summary()
    if hard if hard is not None else cfg.get("hardcases", True):
        hm = {n: reg[n] for n in avail if reg[n].family in ("realtime", "reference")}
        results["hardcases"] = hardcases.run(hm, log=log)
    results["seconds"] = time.perf_counter() - t0
    results["device"] = dict(device_info(), load_average_start=load0)  # after Mitsuba's variant
    results["defaults"] = defaults_mod.compute(results)
    Path(out).mkdir(parents=True, exist_ok=True)
    defaults_mod.write(results["defaults"], Path(out) / "defaults.json")
    if write_defaults is not None and results["defaults"]["methods"]:
        from realtime import defaults as rt_defaults
        path = write_defaults or rt_defaults.TABLE
        defaults_mod.write(results["defaults"], path)
        results["defaults_written"] = str(path)
        log(f"realtime defaults written to {path}")
    paths = report.write(results, out)
    log(f"wrote {', '.join(paths.values())} ({results['seconds']:.0f} s)")
    return results


def list_suite(suite, only=None, method_names=None) -> int:
    """The plan of a suite: cases, resolution, knob points per method; no rendering."""
    reg = methods_mod.registry()
    wanted = suite.get("methods", {})
    if method_names:
        wanted = {m: wanted.get(m, {}) for m in method_names}
    cs, problems = cases_mod.suite_cases(suite)
    total = 0
    for c in cs:
        if only and c.scene not in only:
            continue
        grid = wanted if c.methods is None else c.methods
        n = {m: len(sweep.knob_points(g)) for m, g in grid.items()}
        total += sum(n.values())
        print(f"{c.name:24} {c.camera.width}x{c.camera.height}  " +
              " ".join(f"{m}:{k}" for m, k in n.items()))
    for m in wanted:
        why = reg[m].missing() if m in reg else "no adapter"
        if why:
            print(f"missing: {m}: {why}")
    for p in problems:
        print(f"problem: {p['scene']}: {p['error']}")
    print(f"{total} knob points in {len(cs)} cases")
    return 0


def run(args) -> int:
    if args.compare:
        a, b = (_load_results(p) for p in args.compare)
        for line in compare_mod.compare(a, b):
            print(line)
        return 0
    name = args.suite or ("full" if args.full else "default")
    try:
        suite = cases_mod.load_suite(name)
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.list:
        return list_suite(suite, args.only, args.methods)
    if not args.output:
        print("shellnoise validate: -o DIR is required (or --compare A B, --list)",
              file=sys.stderr)
        return 2
    from mi_shellnoise import files
    if os.path.exists(args.output) and not os.path.isdir(args.output):
        raise files.FileError(f"-o: {args.output} exists and is not a folder; expected the "
                              "report folder")
    files.check_outputs([os.path.join(args.output, f) for f in
                         ("report.md", "report.html", "results.json", "headline.md")],
                        [suite["_path"]], where="-o")
    log = (lambda *a, **k: None) if args.quiet else (lambda *a, **k: print(*a, **k, flush=True))
    from mi_shellnoise import farm
    if args.farm is not None:
        farm.ray_module()                # the one-line error before any work without Ray
    with farm.maybe_session(args) as f:
        res = run_suite(suite, args.output, args.cache, args.only, args.methods,
                        False if args.no_hardcases else None, log,
                        farm=None if isinstance(f, farm.Local) else f,
                        write_defaults=args.write_defaults, progress=not args.quiet)
    if res.get("farm"):
        print(res["farm"])
    missing = [m for m, v in res["methods"].items() if v["missing"]]
    if missing:
        print(f"note: methods missing here: {', '.join(missing)} (see the report)")
    return verdict(res, args.output)


def failed_cases(res: dict) -> list[str]:
    """Names of what failed: cases that raised or could not be built (a scene that cannot be
    loaded, a reference showing only the background), every case when there was no
    reference, and hard-case verdicts that failed."""
    out = []
    for p in res.get("problems", []):
        if "scene" in p and "method" not in p:
            out.append(f"{p['scene']} ({' '.join(str(p.get('error', '')).split())[:120]})")
        elif p.get("method") == "reference":
            out.append(f"every case ({p.get('error')})")
    out += [f"hard case {h['case']} / {h['method']}" for h in res.get("hardcases", [])
            if not h.get("pass")]
    return out


def verdict(res: dict, out_dir) -> int:
    """Exit status of a run: 1 (one line on stderr naming them) when a case failed, 2 when
    nothing ran at all, else 0."""
    bad = failed_cases(res)
    n = len(res.get("cases", []))
    if bad:
        print(f"error: {len(bad)} failed ({n} case(s) scored): {'; '.join(bad)}; see "
              f"{os.path.join(str(out_dir), 'report.md')}", file=sys.stderr)
        return 1
    if n == 0 and not res.get("hardcases"):
        print("error: no case ran (does --only name a scene of the suite?)", file=sys.stderr)
        return 2
    return 0
