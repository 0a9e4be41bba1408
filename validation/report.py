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
                  f"converged references ({results.get('reference_renderer')}); device: "
                  f"{device_line(results)}; load average at start "
                  f"{dev.get('load_average_start', '?')}, at end {dev.get('load_average', '?')}; "
                  f"suite {results['suite'].get('name')}, {results['suite'].get('resolution')} px."),
            ("table", ["case"] + ms, [[c] + [cell.get((c, m), "-") for m in ms] for c in cases_])]


def timing_text(results) -> str:
    s = results["suite"]
    return (f"Timing: {s.get('warmup', 1)} warm-up frame(s), then at least {s.get('repeats', 3)} "
            f"timed frames per point, more (up to {s.get('max_repeats', s.get('repeats', 3))}, "
            f"or {s.get('timing_budget_s', 2.0)} s) until the 95 % confidence interval of the "
            f"median (order statistics, distribution-free) is within "
            f"{100 * float(s.get('timing_rel_ci', 0.05)):g} % of it. ms = the median; two "
            "points whose intervals overlap are a tie (named as such below); a point with fewer "
            "than 6 frames has [min, max] as its interval, at a stated lower coverage.")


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
                     "yes" if used == t["default"] else "NO"])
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
             r["flip"], r["flip_ss"], None if r["flip_ss"] is None else r["flip"] - r["flip_ss"],
             r["ms"], r["ms_ss"], r.get("note", "")]
            for c in results["cases"] for r in c.get("pixel_integration") or []]
    B = [("h", 2, "Error due to pixel integration")]
    if not rows:
        return B + [("p", "No realtime method here has a `supersample` option: not measured.")]
    n = next(r["supersample"] for c in results["cases"] for r in c.get("pixel_integration") or [])
    return B + [("p", f"Each realtime method's default setting with one sample per pixel and "
                      f"supersampled {n}x{n} (box filter, as the reference), against the same "
                      "reference: the difference is the error due to pixel integration, what "
                      f"remains at {n}x{n} the method's own approximation."),
                ("table", ["case", "method", "default", "FLIP", f"FLIP {n}x{n}",
                           "due to pixel integration", "ms", f"ms {n}x{n}", "note"], rows)]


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
            ("table", ["case", "Gaussians", "renderer", "spp", "noise RMSE", "e_min", "target",
                       "converged", "FLIP(A,B)", "render s", "cached", "oracle |diff|",
                       "noise there"], rows)]


def _ci(p) -> str:
    t = p.get("timing")
    if not t:
        return "-"
    return f"{fmt(t['ci'][0], 3)}-{fmt(t['ci'][1], 3)} ({100 * t['coverage']:.0f}%)"


def scene_blocks(scene, cases, out: Path, in_use: dict) -> list:
    B = [("h", 2, f"Scene {scene}")]
    if cases[0].get("description"):
        B.append(("p", cases[0]["description"]))
    png, svg = figures.pareto_plot(scene, cases, out, in_use)
    B.append(("fig", png, f"{scene}: mean FLIP against ms per frame", svg))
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
        B.append(("h", 3, c["name"]))
        if c.get("device"):                       # a farm run: the worker that timed this case
            d = c["device"]
            B.append(("p", f"Every time of this case was measured on farm worker "
                           f"{d.get('worker', '?')}: {d.get('cpu', '?')} ({d.get('cores', '?')} "
                           f"cores), OpenGL {d.get('gl_renderer', '?')}."))
        files = figures.case_grid(c, out)
        B.append(("img", files["grid"], f"{c['name']} grid"))
        rows = []
        for p in c["points"]:
            m = p.get("metrics") or {}
            t = p.get("timing") or {}
            rows.append([key[figures.setting_key(p)], p["label"], p.get("ms"), _ci(p),
                         (f"{fmt(t['q1'], 3)}-{fmt(t['q3'], 3)}" if t else "-"), t.get("n"),
                         m.get("rmse"), m.get("psnr"), m.get("ssim"), m.get("flip"),
                         m.get("de_mean"), m.get("de_p95"), ",".join(p.get("pareto", [])) or "",
                         p.get("error") or ("" if p["finite"] else "NON-FINITE")])
        la = c.get("load_average", {})
        B.append(("p", f"Load average (1 min) {la.get('start', ['?'])[0]} at the start of the "
                       f"case, {la.get('end', ['?'])[0]} at its end."))
        B.append(("table", ["#", "setting", "ms", "95% CI", "IQR", "n", "RMSE", "PSNR", "SSIM",
                            "FLIP", "dE mean", "dE p95", "Pareto on", "error"], rows))
    return B


def build(results: dict, out: Path) -> list:
    """Write images and plots; return the document's blocks."""
    dev = results.get("device", {})
    B = [("h", 1, f"shellnoise validation: suite {results['suite']['name']}")]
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
    B += pixel_blocks(results)
    B += reference_blocks(results)
    from realtime import defaults as rt_defaults
    in_use = {m: t.get("default") for m, t in rt_defaults.table().get("methods", {}).items()}
    scenes = {}
    for c in results["cases"]:
        scenes.setdefault(c["scene"], []).append(c)
    for scene, cases in scenes.items():
        B += scene_blocks(scene, cases, out, in_use)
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
