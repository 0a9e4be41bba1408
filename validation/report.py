"""The report of a run: ``report.md``, ``report.html``, ``headline.md``, ``results.json``,
images and plots.

What it says, in reading order: a summary paragraph (``summary``: per scene, the best setting
at 16 ms, 33 ms and without a limit, and the best realtime image's distance from the reference),
the device and its load, the realtime defaults this run measured (``defaults``), the headline
table, the fastest point reaching each FLIP target (ties in time named), the references, then
per scene its error-vs-time plot (``figures``), the key of its settings and per case an image
grid and every point's numbers. The blocks are written by ``document``; ``compare`` diffs runs.
"""
from __future__ import annotations

import json
from pathlib import Path

from mi_shellnoise.files import write_text

from . import figures, summary
from .document import fmt, to_html, to_markdown
from .knobs import same

best_points = figures.best_points


def headline(results) -> list:
    """Per case and method: the best FLIP, its ms and knobs (docs/PERFORMANCE.md's table)."""
    rows = []
    for c in results["cases"]:
        for m, i in best_points(c).items():
            p = c["points"][i]
            rows.append({"case": c["name"], "method": m, "knobs": p["knobs"],
                         "flip": p["metrics"]["flip"], "rmse": p["metrics"]["rmse"],
                         "ms": p["ms"]})
    return rows


def device_line(results) -> str:
    dev = results.get("device", {})
    return (f"{dev.get('cpu', '?')} ({dev.get('cores', '?')} cores), OpenGL "
            f"{dev.get('gl_renderer', '?')}, Mitsuba {dev.get('mitsuba_variant', '?')}")


def headline_blocks(results) -> list:
    """The compact headline (docs/PERFORMANCE.md): per case, each method's best FLIP / its ms per frame."""
    rows = headline(results)
    ms = list(dict.fromkeys(r["method"] for r in rows))
    cell = {(r["case"], r["method"]): f"{r['flip']:.3f} / {fmt(r['ms'], 3)}" for r in rows}
    cases_ = list(dict.fromkeys(r["case"] for r in rows))
    dev = results.get("device", {})
    return [("p", f"Best mean FLIP (lower is better) / ms per frame at that setting, against "
                  f"{references_phrase(results)} ({results.get('reference_renderer')}); device: "
                  f"{device_line(results)}; load average at start "
                  f"{dev.get('load_average_start', '?')}, at end {dev.get('load_average', '?')}; "
                  f"suite {results['suite'].get('name')}, {results['suite'].get('resolution')} px."),
            ("table", ["case"] + ms, [[c] + [cell.get((c, m), "-") for m in ms] for c in cases_])]


def references_phrase(results) -> str:
    """"converged references" when every case's reference converged; else says which not."""
    cs = results.get("cases", [])
    bad = [c["name"] for c in cs if c["reference"].get("converged") is False]
    if not bad:
        return "converged references"
    return (f"references of which {len(cs) - len(bad)} of {len(cs)} converged (not: "
            f"{', '.join(bad)}; their noise is an error floor, see References)")


def timing_text(results) -> str:
    s = results["suite"]
    warm = (f"{s.get('warmup', 1)} warm-up frame(s) (never timed)" if s.get("warmup", 1) else
            "no warm-up frame (warmup = 0: each point's first frame, with its compilation, is "
            "timed)")
    return (f"Timing: {warm}, then at least {s.get('repeats', 3)} "
            f"timed frames per point, more (up to {s.get('max_repeats', s.get('repeats', 3))}, "
            f"or {s.get('timing_budget_s', 2.0)} s) until the 95 % confidence interval of the "
            f"median (order statistics, distribution-free) is within "
            f"{100 * float(s.get('timing_rel_ci', 0.05)):g} % of it. ms = the median; two "
            "points whose intervals overlap are a tie (named as such below); a point with fewer "
            "than 6 frames has [min, max] as its interval, at a stated lower coverage. Each "
            "setting is timed once per run (the pixel-integration table reuses the sweep's "
            "timing of the same setting). Work = the frame's counted Gaussian evaluations "
            "(realtime methods; see Work).")


def defaults_blocks(results) -> list:
    tab = results.get("defaults")
    if not tab or not tab.get("methods"):
        return []
    from realtime import defaults as rt_defaults
    inuse = rt_defaults.table().get("methods", {})
    B = [("h", 2, "Realtime defaults from this run"),
         ("p", f"Rule: {tab['rule']}. The packaged table (realtime/defaults.json) is what the "
               "renderers start from; `shellnoise validate --write-defaults` writes this run's "
               "choice there" + (" (this run wrote it)." if results.get("defaults_written")
                                 else "."))]
    rows = []
    for m, t in tab["methods"].items():
        c, b = t["candidates"][t["index"]], t["candidates"][t["best"]]
        used = inuse.get(m, {}).get("default")
        rows.append([m, json.dumps(t["default"]), c["flip"], c["ms"],
                     json.dumps(b["knobs"]), b["flip"], b["ms"], len(t["cases"]),
                     json.dumps(used) if used is not None else "none",
                     "yes" if used is not None and same(m, used, t["default"], "realtime")
                     else "NO"])
    B.append(("p", "same = the two settings render the same once every default is filled in "
                   "(`{\"weight\": 0}` is `{\"footprint\": \"box\", \"ns\": 0, \"weight\": 0}`)."))
    B.append(("table", ["method", "knee (this run)", "FLIP", "ms", "best setting", "FLIP", "ms",
                        "cases", "packaged default", "same"], rows))
    return B


def fastest_blocks(results) -> list:
    targets = results["suite"].get("flip_targets", [])
    if not targets:
        return []
    rows = []
    for c in results["cases"]:
        ties = c.get("fastest_flip_ties", {})
        row = [c["name"]]
        for t in targets:
            best = c["fastest_flip"].get(str(t))
            tied = ties.get(str(t)) or []
            shown = ", ".join(tied[:3]) + (f" and {len(tied) - 3} more" if len(tied) > 3 else "")
            row.append("none" if not best else best + (f" (tie in time: {shown})"
                                                       if tied else ""))
        rows.append(row)
    return [("h", 2, "Fastest point reaching a FLIP target"),
            ("p", "Points whose timing interval overlaps the fastest one's are a tie: listed "
                  "after it, not ranked."),
            ("table", ["case"] + [f"FLIP <= {t}" for t in targets], rows)]


def _knobs_text(knobs: dict) -> str:
    return json.dumps(knobs) if knobs else "code defaults"


def pixel_blocks(results) -> list:
    rows = [[c["name"], r["method"], _knobs_text({k: v for k, v in r["knobs"].items()
                                                  if k != "supersample"}),
             r["flip"], r["flip_ss"],
             None if r["flip_ss"] is None or r["flip"] is None else r["flip"] - r["flip_ss"],
             _ms_ci(r["ms"], r.get("timing")), _ms_ci(r["ms_ss"], r.get("timing_ss")),
             _work(r.get("work")), _work(r.get("work_ss")),
             "; ".join(x for x in (f"1 sample: timed as sweep point {r['timed_as']}"
                                   if r.get("timed_as") else "", r.get("note", "")) if x)]
            for c in results["cases"] for r in c.get("pixel_integration") or []]
    B = [("h", 2, "Error due to pixel integration")]
    if not rows:
        return B + [("p", "No realtime method here has a `supersample` option: not measured.")]
    n = next(r["supersample"] for c in results["cases"] for r in c.get("pixel_integration") or [])
    return B + [("p", f"Each realtime method's default setting with one sample per pixel and "
                      f"supersampled {n}x{n} (box filter, as the reference), against the same "
                      "reference: the difference is the error due to pixel integration, what "
                      f"remains at {n}x{n} the method's own approximation. ms: the median "
                      "[95 % interval] of the one-sample setting, the sweep's own point where "
                      "the sweep has it (one timing per setting per run); the "
                      f"{n}x{n} frame is rendered once for its error: its ms is that one "
                      "frame's (first use included), not a timing."),
                ("table", ["case", "method", "default", "FLIP", f"FLIP {n}x{n}",
                           "due to pixel integration", "ms", f"ms {n}x{n} (one frame)", "work",
                           f"work {n}x{n}", "note"], rows)]


def _ms_ci(ms, t) -> str:
    if ms is None:
        return "-"
    ci = (t or {}).get("ci")
    return fmt(ms, 3) + (f" [{fmt(ci[0], 3)}-{fmt(ci[1], 3)}]" if ci else "")


def _work(w) -> str:
    return figures.compact(float(w["gaussian_evaluations"])) if w else "-"


def reference_blocks(results) -> list:
    rows = []
    for c in results["cases"]:
        r = c["reference"]
        oc = r.get("oracle_check") or {}
        rows.append([c["name"], c["gaussians"], r["renderer"], r["spp"], r["noise_rmse"],
                     r.get("e_min"), r.get("target_noise"), r.get("converged"), r["noise_flip"],
                     r["seconds"], r["cached"], oc.get("mean_abs_diff"),
                     oc.get("reference_noise_at_pixels")])
    return [("h", 2, "References"),
            ("p", "Reference noise = RMSE of the reference against its own limit, estimated "
                  "as rms(A - B) / 2 from two independent half-sample images; target = "
                  "noise_ratio x the smallest RMSE of a realtime method (e_min). Oracle check: "
                  "mean |reference - float64 oracle| at a few content pixels (4x4 box grid)."),
            ("p", convergence_text(results)),
            ("table", ["case", "Gaussians", "renderer", "spp", "noise RMSE", "e_min", "target",
                       "converged", "FLIP(A,B)", "render s", "cached", "oracle |diff|",
                       "noise there"], rows)]


def convergence_text(results) -> str:
    """Which references converged, and for the others the error floor their noise sets."""
    cs = results.get("cases", [])
    bad = [c for c in cs if c["reference"].get("converged") is False]
    if not bad:
        return (f"Converged: every reference ({len(cs)}) has its noise under its target, so "
                "each method's measured RMSE is its own within 0.5 %.")
    parts = []
    for c in bad:
        r = c["reference"]
        why = (f"reference_max_spp ({r.get('max_spp')})" if r.get("max_spp") and
               r["spp"] >= r["max_spp"] else f"the time budget (reference_budget_s "
               f"{fmt(r.get('budget_s'))} s)")
        parts.append(f"**{c['name']}**: not converged, noise {r['noise_rmse']:.2g} against a "
                     f"target of {r.get('target_noise') or 0:.2g} at {r['spp']} spp (stopped "
                     f"by {why}); FLIP(A, B) {r['noise_flip']:.3g}")
    return ("; ".join(parts) + ". Where a reference is not converged its noise n is an error "
            "floor: a method of true RMSE e measures sqrt(e^2 + n^2), so no measured RMSE is "
            "below n, differences between settings whose RMSE is within about n of it are not "
            "resolved, and FLIP differences below the FLIP(A, B) of the reference's halves are "
            "its noise. Raise reference_max_spp or reference_budget_s to converge it.")


def timing_blocks(results) -> list:
    """Where the timing criterion (interval within timing_rel_ci) was missed, and what the
    ranking means then."""
    pts = [(c["name"], p) for c in results.get("cases", []) for p in c["points"]
           if (p.get("timing") or {}).get("met") is not None]
    if not pts:
        return []
    missed = [(n, p) for n, p in pts if not p["timing"]["met"]]
    rel = 100 * float(results["suite"].get("timing_rel_ci", 0.05))
    B = [("h", 2, "Timing precision")]
    if not missed:
        return B + [("p", f"The timing criterion (95 % interval of the median within "
                          f"{rel:g} % of it) was met by every point ({len(pts)}).")]
    stops = {"max_repeats": "the frame cap (max_repeats)", "budget": "the time budget "
             "(timing_budget_s)", "fixed": "a fixed frame count (max_repeats = repeats)"}
    by = {}
    for _, p in missed:
        by[p["timing"].get("stop")] = by.get(p["timing"].get("stop"), 0) + 1
    B.append(("p", f"The timing criterion (95 % interval of the median within {rel:g} % of "
                   f"it) was missed by {len(missed)} of {len(pts)} points, stopped by "
                   + ", ".join(f"{stops.get(k, k)}: {v}" for k, v in by.items()) + ". "
                   "For those points the median is known only to within its interval: read "
                   "the interval, not the median. Two settings whose intervals overlap are a "
                   "tie, not ranked (the fastest-point table names them); a budget answer in "
                   "the summary whose interval crosses the budget is marked uncertain (the "
                   "setting may not fit it on this device); the defaults' rule treats a tie in "
                   "time as a tie. The counted work (Work) has no such noise."))
    missed.sort(key=lambda t: -t[1]["timing"].get("rel_half_width", 0))
    rows = [[n, p["label"], p["ms"], _ci(p), f"{100 * p['timing'].get('rel_half_width', 0):.0f}%",
             p["timing"]["n"], stops.get(p["timing"].get("stop"), "-")] for n, p in missed[:40]]
    if len(missed) > 40:
        rows.append(["...", f"and {len(missed) - 40} more (results.json)", None, "", "", None, ""])
    B.append(("table", ["case", "setting", "ms", "95% CI", "half-width", "n", "stopped by"],
              rows))
    return B


def work_blocks(results) -> list:
    """What the counted work is and what it does not capture."""
    if not any(p.get("work") for c in results.get("cases", []) for p in c["points"]):
        return []
    return [("h", 2, "Work: a cost that travels between devices"),
            ("p", "Beside its milliseconds, every realtime setting's frame is counted once "
                  "(`Renderer.count_work`): fragments rasterized by its splat draws (whatever "
                  "the depth test or a discard keeps), full-screen fragments, splats drawn, "
                  "pixel footprints solved, sort keys, ray-march loop iterations, bytes read "
                  "back. The plots' work axis is the Gaussian evaluations these imply: "
                  "group x (fragments + 4 x splats + footprints) + march iterations (group = "
                  "Gaussians per kernel). GL's rasterization rules fix these counts: the same "
                  "setting counts the same on any device (up to edge pixels), so the fronts "
                  "on the work axis are the ones to read for a GPU when this run's "
                  "milliseconds are a software rasterizer's. Not captured: the cost per "
                  "unit differs by method (a march iteration evaluates one Gaussian at up to 8 "
                  "samples, a fragment a closed-form line integral per Gaussian, a vertex a "
                  "projection), blending and render-target bandwidth (oit writes two RGBA32F "
                  "targets per fragment, sorted one), memory traffic and latency (the march's "
                  "list gathers), the sort's own cost (n log n, and on llvmpipe a CPU sort with "
                  "a key readback), divergence, the full-screen passes (counted as fragments, "
                  "not as evaluations), the lit passes (shadow maps through the splat draws "
                  "are counted; surfaces and the shading pass are not), driver overhead, and "
                  "the Mitsuba references (not counted: they appear on the ms plots only).")]


def _ci(p) -> str:
    t = p.get("timing")
    if not t:
        return "-"
    return f"{fmt(t['ci'][0], 3)}-{fmt(t['ci'][1], 3)} ({100 * t['coverage']:.0f}%)"


_PLOTS: dict = {}       # (out, scene, axis) -> (content key, png, svg): replotted on change


def scene_plot(scene, cases, out: Path, in_use: dict, axis: str):
    """(png relative to ``out``, svg) of a scene's plot, drawn again only when its cases
    changed since the last rebuild of this run's report."""
    from .sweep import dumps
    key = hash(dumps([[c["name"], c.get("seconds")] for c in cases]))
    name = f"{scene}_flip" + ("_work" if axis == "work" else "")
    memo = _PLOTS.get((str(out), scene, axis))
    if memo and memo[0] == key and (out / "plots" / f"{name}.png").exists():
        return memo[1], memo[2]
    _, svg = figures.pareto_plot(scene, cases, out / "plots" / f"{name}.png", in_use, axis=axis)
    _PLOTS[(str(out), scene, axis)] = (key, f"plots/{name}.png", svg)
    return f"plots/{name}.png", svg


def case_files(c, out: Path) -> dict:
    """The case's pictures (paths relative to ``out``): those of its folder, or drawn into
    ``out/cases/<case>/`` for results that were never stored (``store``)."""
    if c.get("files"):
        return c["files"]
    from . import store
    d = store.folder(out, c["name"])
    d.mkdir(parents=True, exist_ok=True)
    c["files"] = {k: f"{store.CASES}/{d.name}/{v}" for k, v in figures.case_grid(c, d).items()}
    return c["files"]


def scene_blocks(scene, cases, out: Path, in_use: dict, pending=()) -> list:
    """A scene's plots (drawn once its views are all done: while a run goes on, each case
    shows its own plot), the key of its settings, its cases."""
    B = [("h", 2, f"Scene {scene}")]
    if cases[0].get("description"):
        B.append(("p", cases[0]["description"]))
    waiting = [n for n in pending if n.split("/")[0] == scene]
    if waiting:
        B.append(("p", f"The scene's plots are drawn when its views are done ({', '.join(waiting)} "
                       "still to run); each case below shows its own."))
    else:
        png, svg = scene_plot(scene, cases, out, in_use, "ms")
        B.append(("fig", png, f"{scene}: mean FLIP against ms per frame (bars: 95 % "
                              "intervals)", svg))
        if any(p.get("work") for c in cases for p in c["points"]):
            png, svg = scene_plot(scene, cases, out, in_use, "work")
            B.append(("fig", png, f"{scene}: mean FLIP against counted work (Gaussian "
                                  "evaluations per frame; realtime methods)", svg))
    key = figures.scene_key(cases)
    per = {}
    for c in cases:
        for p in c["points"]:
            per.setdefault(figures.setting_key(p), {})[c["view"]] = p
    rows = []
    for k, n in key.items():
        ps = per[k]
        p0 = next(iter(ps.values()))
        rows.append([n, p0["label"]] + [
            (f"{ps[c['view']]['metrics']['flip']:.4f} / {fmt(ps[c['view']]['ms'], 3)}"
             if c["view"] in ps and ps[c["view"]].get("metrics") else "-") for c in cases])
    B.append(("p", "Key of the plot's numbers (FLIP / median ms per view; the plot writes the "
                   "settings of the front's points out)."))
    B.append(("table", ["#", "setting"] + [c["view"] for c in cases], rows))
    for c in cases:
        B += case_blocks(c, key, out, own_plot=bool(waiting))
    return B


def case_blocks(c, key: dict, out: Path, own_plot: bool = False) -> list:
    B = [("h", 3, c["name"])]
    if c.get("device"):                       # a farm run: the worker that timed this case
        d = c["device"]
        B.append(("p", f"Every time of this case was measured on farm worker "
                       f"{d.get('worker', '?')}: {d.get('cpu', '?')} ({d.get('cores', '?')} "
                       f"cores), OpenGL {d.get('gl_renderer', '?')}."))
    files = case_files(c, out)
    if own_plot and files.get("plot"):
        B.append(("img", files["plot"], f"{c['name']}: mean FLIP against ms per frame"))
    B.append(("img", files["grid"], f"{c['name']} grid"))
    rows = []
    for p in c["points"]:
        m = p.get("metrics") or {}
        t = p.get("timing") or {}
        rows.append([key[figures.setting_key(p)], p["label"], p.get("ms"), _ci(p),
                     (f"{fmt(t['q1'], 3)}-{fmt(t['q3'], 3)}" if t else "-"), t.get("n"),
                     "" if t.get("met", True) else "no", _work(p.get("work")),
                     m.get("rmse"), m.get("psnr"), m.get("ssim"), m.get("flip"),
                     m.get("de_mean"), m.get("de_p95"),
                     ",".join(p.get("pareto", [])) or "", ",".join(p.get("pareto_work", [])) or "",
                     p.get("error") or ("" if p["finite"] else "NON-FINITE")])
    la = c.get("load_average", {})
    B.append(("p", f"Load average (1 min) {la.get('start', ['?'])[0]} at the start of the "
                   f"case, {la.get('end', ['?'])[0]} at its end; {fmt(c.get('seconds'), 3)} s. "
                   f"Folder: `{store_folder(c)}` (every number of the case, its pictures)."))
    B.append(("table", ["#", "setting", "ms", "95% CI", "IQR", "n", "CI met", "work", "RMSE",
                        "PSNR", "SSIM", "FLIP", "dE mean", "dE p95", "front (ms)",
                        "front (work)", "error"], rows))
    return B


def store_folder(c) -> str:
    from . import store
    return f"{store.CASES}/{store.slug(c['name'])}/"


def build(results: dict, out: Path) -> list:
    """Write images and plots; return the document's blocks."""
    dev = results.get("device", {})
    B = [("h", 1, f"shellnoise validation: suite {results['suite']['name']}")]
    if results.get("complete") is False:
        B.append(("p", f"**Partial report**: {len(results['cases'])} case(s) finished so far "
                       "(the run is going on, or was stopped: `shellnoise validate ... "
                       "--resume` finishes it without rendering these again)."))
    if results.get("resumed"):
        B.append(("p", f"Resumed: {len(results['resumed'])} case(s) were taken from an earlier "
                       f"run's folders with the same settings ({', '.join(results['resumed'])})."))
    B.append(("p", summary.paragraph(results)))
    B.append(("h", 2, "Device and run"))
    B.append(("p", f"Run {results.get('started', '')}, {fmt(results.get('seconds'))} s. Device: "
                   f"{device_line(results)}; load average (1, 5, 15 min) at start "
                   f"{dev.get('load_average_start', '?')}, at end {dev.get('load_average', '?')} "
                   "(other processes lengthen frames: compare times within one run). "
                   + timing_text(results)))
    B.append(("table", ["package", "version"], sorted(results.get("versions", {}).items())))
    B.append(("h", 2, "Methods"))
    B.append(("table", ["method", "family", "status"],
              [[m, v["family"], "ok" if not v["missing"] else "MISSING: " + v["missing"]]
               for m, v in results["methods"].items()]))
    if results.get("problems"):
        B.append(("h", 2, "Problems"))
        B.append(("table", ["where", "error"], [[p.get("scene") or p.get("method") or "?",
                                                 p["error"]] for p in results["problems"]]))
    B += defaults_blocks(results)
    B.append(("h", 2, "Headline"))
    B += headline_blocks(results)
    B.append(("h", 2, "Each method's best FLIP, its knobs and its cost"))
    B.append(("table", ["case", "method", "knobs", "FLIP", "RMSE", "ms/frame"],
              [[r["case"], r["method"], json.dumps(r["knobs"]), r["flip"], r["rmse"], r["ms"]]
               for r in headline(results)]))
    B += fastest_blocks(results)
    B += timing_blocks(results)
    B += work_blocks(results)
    B += pixel_blocks(results)
    B += reference_blocks(results)
    from realtime import defaults as rt_defaults
    in_use = {m: t.get("default") for m, t in rt_defaults.table().get("methods", {}).items()}
    scenes = {}
    for c in results["cases"]:
        scenes.setdefault(c["scene"], []).append(c)
    for scene, cases in scenes.items():
        B += scene_blocks(scene, cases, out, in_use, results.get("pending") or ())
    hc = results.get("hardcases")
    if hc:
        B.append(("h", 2, "Hard cases"))
        B.append(("p", "Pass: finite image, every pixel within the convex hull bound "
                       "[0, max(colours, background)] of emission-absorption, and, for methods "
                       "with a stated tolerance, RMSE against the float64 oracle under it."))
        B.append(("table", ["case", "method", "pass", "finite", "in bounds", "RMSE vs oracle",
                            "tolerance", "ms", "note"],
                  [[h["case"], h["method"], h["pass"], h.get("finite"), h.get("in_bounds"),
                    h.get("rmse_oracle"), h.get("tolerance"), h.get("ms"), h.get("note", "")]
                   for h in hc]))
    return B


def write(results: dict, out) -> dict:
    """Write report.md, report.html, headline.md and results.json into ``out``."""
    from .sweep import dumps
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    blocks = build(results, out)
    results["headline"] = headline(results)
    results["summary"] = summary.paragraph(results)
    write_text(out / "report.md", to_markdown(blocks))
    write_text(out / "headline.md", to_markdown(
        [("p", results["summary"])] + headline_blocks(results)))
    write_text(out / "report.html", to_html(blocks))
    write_text(out / "results.json", dumps(results))
    return {k: str(out / k) for k in ("report.md", "report.html", "results.json")}
