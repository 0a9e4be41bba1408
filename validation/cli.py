"""``shellnoise validate [SUITE] -o DIR [--full] [--resume] [--compare A B]``: error against
converged references versus time and counted work, with a report (DIR/report.md, report.html,
results.json) rebuilt after every case, each case kept in DIR/cases/CASE/ (``--resume`` takes
those complete with the same settings instead of rendering them again).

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
from pathlib import Path

from . import cases as cases_mod
from . import compare as compare_mod, defaults as defaults_mod
from . import figures, hardcases, methods as methods_mod, progress, report, store, sweep
from .refcache import RefCache


def configure(p):
    p.add_argument("suite", nargs="?", default=None, help="suite name or TOML (default: default)")
    p.add_argument("-o", "--output", help="report folder (report.md, report.html, "
                   "results.json; each finished case in DIR/cases/CASE/)")
    p.add_argument("--full", action="store_true", help="the full suite (paper scenes, full size)")
    p.add_argument("--compare", nargs=2, metavar=("A", "B"), help="what changed between two "
                   "runs (folders or results.json), or two devices side by side; renders nothing")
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
    p.add_argument("--resume", action="store_true", help="take the cases complete in "
                   "DIR/cases/ with the same settings from an earlier run (stopped or not) "
                   "instead of rendering them again")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    from mi_shellnoise import farm
    farm.add_arguments(p, "cases (each case's timings stay on the one worker that ran it)")


class CompareError(ValueError):
    """A ``--compare`` argument that is not a run's results: names the file."""


def _load_results(path) -> dict:
    """A run's results: its folder or its results.json (refused in one line naming it)."""
    from mi_shellnoise import files
    p = Path(path)
    if p.is_dir():
        if not (p / "results.json").exists():
            raise CompareError(f"--compare: {path}: no results.json in this folder; expected "
                               "a run's folder (shellnoise validate -o FOLDER) or its "
                               "results.json")
        p = p / "results.json"
    elif not p.exists():
        raise CompareError(f"--compare: {path}: no such file or folder; expected a run's "
                           "folder or its results.json")
    try:
        data = json.loads(files.read_bytes(str(p), "--compare", 1 << 30).decode("utf-8"))
    except files.FileError as e:
        raise CompareError(str(e)) from None
    except UnicodeDecodeError:
        raise CompareError(f"--compare: {p}: not UTF-8 text; expected the results.json of a "
                           "shellnoise validate run") from None
    except json.JSONDecodeError as e:
        raise CompareError(f"--compare: {p}: not valid JSON ({e.msg} at line {e.lineno} "
                           f"column {e.colno}); expected the results.json of a shellnoise "
                           "validate run") from None
    if not (isinstance(data, dict) and isinstance(data.get("cases"), list)):
        raise CompareError(f"--compare: {p}: not the results of a shellnoise validate run "
                           "(no list of cases)")
    return data


VALIDATE_EXTRA = {"skimage": "scikit-image", "flip_evaluator": "flip-evaluator",
                  "adjustText": "adjustText", "matplotlib": "matplotlib",
                  "colour": "colour-science"}


def check_extra() -> None:
    """The modules scoring and plotting need (the ``validate`` extra), checked before any
    work: one line naming what is missing and the install command."""
    import importlib.util
    missing = []
    for mod, pkg in VALIDATE_EXTRA.items():
        try:
            found = importlib.util.find_spec(mod) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            missing.append(pkg)
    if missing:
        raise ExtraMissing(f"shellnoise validate needs the validate extra (missing here: "
                           f"{', '.join(missing)}): pip install shellnoise[validate]")


class ExtraMissing(RuntimeError):
    """A missing optional dependency (one line with its install command)."""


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


def plan(suite: dict, only=None, method_names=None, registry=None) -> dict:
    """What a run will do: settings ``cfg``, the registry, each wanted method's status, the
    available grids, the reference renderer, the cases (after ``only``), the problems found."""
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
    grids = [{n: g for n, g in avail.items() if n in suite_level} if c.methods is None else
             {n: g for n, g in c.methods.items() if n in avail} for c in all_cases]
    refs = [cfg.get("lit_reference", "mitsuba_path") if c.lit else (ref.name if ref else None)
            for c in all_cases]
    return {"cfg": cfg, "registry": reg, "status": status, "available": avail, "reference": ref,
            "cases": all_cases if ref is not None else [], "grids": grids, "refs": refs,
            "problems": problems}


def run_info(results: dict) -> dict:
    """The part of a case's settings that is the run's: the code its numbers come from
    (``store.code_hash``) and the device."""
    dev = results["device"]
    return {"code": store.code_hash(),
            "device": {k: dev.get(k) for k in ("cpu", "cores", "gl_renderer")}}


def case_pictures(res: dict, in_use: dict):
    """The pictures of a finished case, drawn into its folder (``store.write_case``)."""
    def draw(d):
        files = figures.case_grid(res, d)
        if any(p.get("metrics") and p.get("ms") for p in res["points"]):
            figures.pareto_plot(res["scene"], [res], d / "plot.png", in_use)
            files["plot"] = "plot.png"
        return files
    return draw


def run_suite(suite: dict, out, cache_dir=None, only=None, method_names=None,
              hard: bool | None = None, log=print, registry=None, farm=None,
              write_defaults=None, resume: bool = False) -> dict:
    """Run a loaded suite; returns the results dict. Each case is written to
    ``out/cases/<case>/`` when it finishes and the report is rebuilt then (``progress``);
    ``resume``: cases complete there with the same settings are taken, not rendered again
    (``store``). ``farm``: a ``mi_shellnoise.farm.Farm`` that runs the cases as tasks
    (default: here). ``write_defaults``: a path ("" = the packaged table) to write the run's
    realtime defaults (their knee points, ``validation.defaults``) to; always written to
    ``out/defaults.json``."""
    import mi_shellnoise  # noqa: F401  (points Dr.Jit at a working libLLVM before first use)
    from mi_shellnoise import farm as farm_mod
    load0 = [round(x, 2) for x in os.getloadavg()]
    pl = plan(suite, only, method_names, registry)
    cfg, reg, todo = pl["cfg"], pl["registry"], pl["cases"]
    runner = farm if farm is not None else farm_mod.Local()
    here = isinstance(runner, farm_mod.Local)
    header = {"suite": dict(cfg), "suite_file": suite["_path"],
              "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "device": dict(device_info(), load_average_start=load0), "versions": versions(),
              "methods": pl["status"],
              "reference_renderer": pl["reference"].name if pl["reference"] else None,
              "problems": pl["problems"]}
    header["suite"].setdefault("name", Path(suite["_path"]).stem)
    Path(out).mkdir(parents=True, exist_ok=True)
    store.clean_stale(out)
    state = progress.RunState(out, header, [c.name for c in todo], log)
    info = run_info(header)
    settings = [store.case_settings(c, g, cfg, r, info)
                for c, g, r in zip(todo, pl["grids"], pl["refs"])]
    est = progress.Estimate({c.name: sum(len(sweep.knob_points(g)) for g in gr.values()) or 1
                             for c, gr in zip(todo, pl["grids"])}, {c.name: c.scene for c in todo})
    from realtime import defaults as rt_defaults
    in_use = {m: t.get("default") for m, t in rt_defaults.table().get("methods", {}).items()}
    left = []
    for i, case in enumerate(todo):
        data = store.complete(out, case.name, settings[i]) if resume else None
        if data is None:
            left.append(i)
            continue
        state.add(data, resumed=True)
        log(state.progress(case.name, est))
    if state.resumed:
        state.rebuild()
    reg_h = runner.put(reg if here or registry is not None else None)
    work = [(todo[i], pl["grids"][i], cfg, str(cache_dir or default_cache()), pl["refs"][i],
             reg_h, runner.threads, log if here else None) for i in left]
    for k, out_k in runner.map(run_one_case, work):
        i = left[k]
        case = todo[i]
        for line in out_k["log"]:
            log(line)
        case._gs = None                                   # free the Gaussians of done cases
        if "error" in out_k:
            header["problems"].append({"scene": case.name, "error": out_k["error"]})
            log(state.progress(case.name, est, failed=out_k["error"]))
            continue
        res = out_k["result"]
        store.write_case(out, res, settings[i], case_pictures(res, in_use))
        state.add(res)
        est.done(case.name, res["seconds"])
        state.rebuild()
        log(state.progress(case.name, est))
    if not here:
        header["farm"] = runner.summary()
    if hard if hard is not None else cfg.get("hardcases", True):
        state.hardcases = run_hardcases(out, pl, info, resume, log)
    res = state.results(final=True)
    res["device"] = dict(device_info(), load_average_start=load0)   # after Mitsuba's variant
    if write_defaults is not None and res["defaults"]["methods"]:
        path = write_defaults or rt_defaults.TABLE
        defaults_mod.write(res["defaults"], path)
        res["defaults_written"] = str(path)
        log(f"realtime defaults written to {path}")
    defaults_mod.write(res["defaults"], Path(out) / "defaults.json")
    paths = report.write(res, out)
    log(f"wrote {', '.join(paths.values())} ({res['seconds']:.0f} s)")
    return res


def run_hardcases(out, pl: dict, info: dict, resume: bool, log) -> list:
    """The hard-case suite of the run's available methods, kept in ``out/cases/hardcases``
    (taken from there by ``resume`` when its methods, source and device are the same)."""
    reg = pl["registry"]
    hm = {n: reg[n] for n in pl["available"] if reg[n].family in ("realtime", "reference")}
    settings = {"hardcases": sorted(hm), **info}
    data = store.complete(out, store.HARDCASES, settings) if resume else None
    if data is not None:
        log(f"hard cases: complete in {store.folder(out, store.HARDCASES)} with the same "
            "settings: not rendered again (--resume)")
        return data["hardcases"]
    rows = hardcases.run(hm, log=log)
    store.write_case(out, {"name": store.HARDCASES, "hardcases": rows}, settings, None)
    return rows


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
    if args.output is not None and not args.output.strip():
        print("error: -o: an empty folder name; expected the report folder (-o DIR)",
              file=sys.stderr)
        return 2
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
    check_extra()                        # one line before any work without the validate extra
    log = (lambda *a, **k: None) if args.quiet else (lambda *a, **k: print(*a, **k, flush=True))
    from mi_shellnoise import farm
    if args.farm is not None:
        farm.ray_module()                # the one-line error before any work without Ray
    with farm.maybe_session(args) as f:
        res = run_suite(suite, args.output, args.cache, args.only, args.methods,
                        False if args.no_hardcases else None, log,
                        farm=None if isinstance(f, farm.Local) else f,
                        write_defaults=args.write_defaults, resume=args.resume)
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
