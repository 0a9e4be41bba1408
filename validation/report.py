"""The report of a run: ``report.md``, ``report.html``, ``results.json``, images and plots.

The document is built once as a list of blocks (heading, paragraph, table, image, code) and
written twice, as Markdown and as HTML, so the two never disagree. ``results.json`` holds every
number of the run (no images); :func:`compare` reads two of them and says what got better or
worse (``shellnoise validate --compare A B``).
"""
from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np

from mi_shellnoise import imageio
from mi_shellnoise.files import atomic_path, write_text

from . import images, metrics

PLOT_METRICS = ("flip", "rmse", "de_mean", "de_p95", "dssim")
METHOD_ORDER = ("instancing", "oit", "hybrid", "sorted", "raymarch", "mitsuba_ea",
                "mitsuba_volprim", "oracle")          # one colour per method in every plot
GRID_SCALE = 2


# --------------------------------------------------------------------------- document

def fmt(v, digits=4):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e5):
            return f"{v:.{digits - 1}e}"
        return f"{v:.{digits}g}"
    return str(v)


def to_markdown(blocks) -> str:
    out = []
    for b in blocks:
        kind = b[0]
        if kind == "h":
            out.append("#" * b[1] + " " + b[2])
        elif kind == "p":
            out.append(b[1])
        elif kind == "table":
            head, rows = b[1], b[2]
            out.append("| " + " | ".join(head) + " |")
            out.append("|" + "|".join("---" for _ in head) + "|")
            out += ["| " + " | ".join(fmt(c).replace("|", "/") for c in r) + " |" for r in rows]
        elif kind == "img":
            out.append(f"![{b[2]}]({b[1]})")
        elif kind == "pre":
            out.append("```\n" + b[1] + "\n```")
        out.append("")
    return "\n".join(out)


def to_html(blocks, title="shellnoise validation") -> str:
    e = html.escape
    out = [f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)}</title>",
           "<style>body{font-family:sans-serif;max-width:1400px;margin:auto;padding:1em}"
           "table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #bbb;"
           "padding:2px 6px;text-align:right}th{background:#eee}img{max-width:100%;"
           "image-rendering:pixelated}pre{background:#f4f4f4;padding:.5em}</style></head><body>"]
    for b in blocks:
        kind = b[0]
        if kind == "h":
            out.append(f"<h{b[1]}>{e(b[2])}</h{b[1]}>")
        elif kind == "p":
            out.append(f"<p>{e(b[1])}</p>")
        elif kind == "table":
            out.append("<table><tr>" + "".join(f"<th>{e(h)}</th>" for h in b[1]) + "</tr>")
            out += ["<tr>" + "".join(f"<td>{e(fmt(c))}</td>" for c in r) + "</tr>" for r in b[2]]
            out.append("</table>")
        elif kind == "img":
            out.append(f"<p><img src='{e(b[1])}' alt='{e(b[2])}'></p>")
        elif kind == "pre":
            out.append(f"<pre>{e(b[1])}</pre>")
    out.append("</body></html>")
    return "\n".join(out)


# --------------------------------------------------------------------------- images and plots

def best_points(case) -> dict:
    """Per method, the index of its lowest-FLIP point (ties: faster)."""
    best = {}
    for i, p in enumerate(case["points"]):
        if not p.get("metrics"):
            continue
        k = (p["metrics"]["flip"], p["ms"])
        if p["method"] not in best or k < best[p["method"]][0]:
            best[p["method"]] = (k, i)
    return {m: i for m, (_, i) in best.items()}


def case_images(case, out: Path) -> dict:
    """EXR/PNG of the reference and of each method's best point, error maps, one grid PNG."""
    slug = case["name"].replace("/", "_")
    d = out / "images" / slug
    ref = case["reference"]["image"]
    images.write_exr(d / "reference.exr", ref)
    images.write_png(d / "reference.png", imageio.to_srgb8(ref))
    cells, labels, maps, mlabels = [imageio.to_srgb8(ref)], ["reference"], [], []
    files = {"reference": f"images/{slug}/reference.png"}
    for m, i in best_points(case).items():
        p = case["points"][i]
        images.write_exr(d / f"{m}.exr", p["image"])
        images.write_png(d / f"{m}.png", imageio.to_srgb8(p["image"]))
        em = metrics.error_maps(ref, p["image"])
        images.write_png(d / f"{m}_flip.png", imageio.heat(em["flip"], 1.0))
        images.write_png(d / f"{m}_de.png", imageio.heat(em["de"], 10.0, "inferno"))
        cells.append(imageio.to_srgb8(p["image"]))
        labels.append(f"{m} {p['metrics']['flip']:.3f}")
        maps.append(imageio.heat(em["flip"], 1.0))
        mlabels.append(f"FLIP {m}")
        files[m] = f"images/{slug}/{m}.png"
    noise = np.abs(case["reference"]["a"].astype(np.float64) - case["reference"]["b"]).mean(-1) / 2
    cells_all = cells + [imageio.heat(noise, max(float(noise.max()), 1e-9), "viridis")] + maps
    labels_all = labels + ["ref noise"] + mlabels
    scale = max(GRID_SCALE, -(-192 // ref.shape[1]))
    g = images.grid(cells_all, labels_all, columns=len(cells), scale=scale)
    images.write_png(d / "grid.png", g)
    files["grid"] = f"images/{slug}/grid.png"
    return files


def plot_scene(scene: str, cases: list, metric: str, out: Path) -> str:
    """Error vs ms per frame, one panel per view, Pareto front marked; returns the path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter
    fig, axes = plt.subplots(1, len(cases), figsize=(4.6 * len(cases), 3.8), squeeze=False)
    present = {p["method"] for c in cases for p in c["points"]}
    methods = [m for m in METHOD_ORDER if m in present] + sorted(present - set(METHOD_ORDER))
    colours = {m: plt.cm.tab10((METHOD_ORDER + tuple(methods)).index(m) % 10) for m in methods}
    for ax, c in zip(axes[0], cases):
        pts = [(i, p) for i, p in enumerate(c["points"]) if p.get("metrics")]
        for m in methods:
            xy = [(p["ms"], metrics.error_value(p["metrics"], metric)) for _, p in pts
                  if p["method"] == m]
            if xy:
                x, y = zip(*xy)
                ax.scatter(x, y, s=18, color=colours[m], label=m, alpha=0.8)
        front = [c["points"][i] for i in c["fronts"].get(metric, [])]
        if front:
            x = [p["ms"] for p in front]
            y = [metrics.error_value(p["metrics"], metric) for p in front]
            ax.step(x, y, where="post", color="k", lw=1, label="Pareto front")
            ax.scatter(x, y, s=50, facecolors="none", edgecolors="k")
        noise = c["reference"]["noise_rmse"]
        if metric == "rmse" and noise:
            ax.axhline(noise, color="grey", ls=":", lw=1, label="reference noise")
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        lo, hi = ax.get_xlim()
        narrow = hi < 10 * lo          # within a decade: label every minor tick
        ax.xaxis.set_minor_formatter(FuncFormatter(
            lambda v, _, n=narrow: f"{v:.3g}" if n or str(f"{v:.1e}")[0] in "25" else ""))
        if metric in ("rmse", "de_mean", "de_p95", "dssim"):
            ax.set_yscale("log")
        ax.set_xlabel("ms per frame")
        ax.set_ylabel(metrics.LABEL[metric])
        ax.set_title(c["name"], fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "plots" / f"{scene}_{metric}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return f"plots/{scene}_{metric}.png"


# --------------------------------------------------------------------------- the report

def headline(results) -> list:
    """Per case and method: the best FLIP, its ms and knobs (the README's table)."""
    rows = []
    for c in results["cases"]:
        for m, i in best_points(c).items():
            p = c["points"][i]
            rows.append({"case": c["name"], "method": m, "knobs": p["knobs"],
                         "flip": p["metrics"]["flip"], "rmse": p["metrics"]["rmse"],
                         "ms": p["ms"]})
    return rows


def headline_blocks(results) -> list:
    """The compact headline (README): per case, each method's best FLIP / its ms per frame."""
    rows = headline(results)
    ms = list(dict.fromkeys(r["method"] for r in rows))
    cell = {(r["case"], r["method"]): f"{r['flip']:.3f} / {fmt(r['ms'], 3)}" for r in rows}
    dev = results.get("device", {})
    cases_ = list(dict.fromkeys(r["case"] for r in rows))
    return [("p", f"Best mean FLIP (lower is better) / ms per frame at that setting, against "
                  f"converged Mitsuba emission-absorption references; device: {dev.get('cpu', '?')} "
                  f"({dev.get('cores', '?')} cores), {dev.get('gl_renderer', '?')}; suite "
                  f"{results['suite'].get('name')}, {results['suite'].get('resolution')} px."),
            ("table", ["case"] + ms, [[c] + [cell.get((c, m), "-") for m in ms] for c in cases_])]


def build(results: dict, out: Path) -> list:
    """Write images and plots; return the document's blocks."""
    dev = results.get("device", {})
    B = [("h", 1, f"shellnoise validation: suite {results['suite']['name']}")]
    B.append(("p", f"Run {results.get('started', '')}, {fmt(results.get('seconds'))} s. Device: "
                   f"{dev.get('cpu', '?')} ({dev.get('cores', '?')} cores), OpenGL "
                   f"{dev.get('gl_renderer', '?')}, Mitsuba variant {dev.get('mitsuba_variant', '?')}; "
                   f"load average (1, 5, 15 min) at start {dev.get('load_average_start', '?')}, "
                   f"at end {dev.get('load_average', '?')} (other processes perturb timings: "
                   "compare ms within one run, and read differences under ~20% as noise). All "
                   "times on this device in this run; ms per frame = median of repeated frames "
                   "after warm-up."))
    B.append(("table", ["package", "version"], sorted(results.get("versions", {}).items())))
    B.append(("h", 2, "Methods"))
    B.append(("table", ["method", "family", "status"],
              [[m, v["family"], "ok" if not v["missing"] else "MISSING: " + v["missing"]]
               for m, v in results["methods"].items()]))
    if results.get("problems"):
        B.append(("h", 2, "Problems"))
        B.append(("table", ["where", "error"], [[p.get("scene") or p.get("method") or "?",
                                                 p["error"]] for p in results["problems"]]))
    B.append(("h", 2, "Headline"))
    B += headline_blocks(results)
    B.append(("h", 2, "Each method's best FLIP, its knobs and its cost"))
    B.append(("table", ["case", "method", "knobs", "FLIP", "RMSE", "ms/frame"],
              [[r["case"], r["method"], json.dumps(r["knobs"]), r["flip"], r["rmse"], r["ms"]]
               for r in headline(results)]))
    targets = results["suite"].get("flip_targets", [])
    if targets:
        B.append(("h", 2, "Fastest point reaching a FLIP target"))
        B.append(("table", ["case"] + [f"FLIP <= {t}" for t in targets],
                  [[c["name"]] + [c["fastest_flip"].get(str(t)) or "none" for t in targets]
                   for c in results["cases"]]))
    B.append(("h", 2, "References"))
    B.append(("p", "Reference noise = RMSE of the reference against its own limit, estimated "
                   "as rms(A - B) / 2 from two independent half-sample images; target = "
                   "noise_ratio x the smallest RMSE of a realtime method (e_min). Oracle check: "
                   "mean |reference - float64 oracle| at a few content pixels (4x4 box grid)."))
    rows = []
    for c in results["cases"]:
        r = c["reference"]
        oc = r.get("oracle_check") or {}
        rows.append([c["name"], c["gaussians"], r["renderer"], r["spp"], r["noise_rmse"],
                     r.get("e_min"), r.get("target_noise"), r.get("converged"), r["noise_flip"],
                     r["seconds"], r["cached"], oc.get("mean_abs_diff"),
                     oc.get("reference_noise_at_pixels")])
    B.append(("table", ["case", "Gaussians", "renderer", "spp", "noise RMSE", "e_min", "target",
                        "converged", "FLIP(A,B)", "render s", "cached", "oracle |diff|",
                        "noise there"], rows))
    scenes = {}
    for c in results["cases"]:
        scenes.setdefault(c["scene"], []).append(c)
    for scene, cases in scenes.items():
        B.append(("h", 2, f"Scene {scene}"))
        if cases[0].get("description"):
            B.append(("p", cases[0]["description"]))
        for metric in PLOT_METRICS:
            B.append(("img", plot_scene(scene, cases, metric, out), f"{scene} {metric}"))
        for c in cases:
            B.append(("h", 3, c["name"]))
            if c.get("device"):                   # a farm run: the worker that timed this case
                d = c["device"]
                B.append(("p", f"Every time of this case was measured on farm worker "
                               f"{d.get('worker', '?')}: {d.get('cpu', '?')} ({d.get('cores', '?')} "
                               f"cores), OpenGL {d.get('gl_renderer', '?')}."))
            files = case_images(c, out)
            B.append(("p", "Top: reference and each method's lowest-FLIP point (label: FLIP). "
                           "Bottom: reference noise |A - B| / 2 and the FLIP error maps."))
            B.append(("img", files["grid"], f"{c['name']} grid"))
            rows = []
            for i, p in enumerate(c["points"]):
                m = p.get("metrics") or {}
                rows.append([p["label"], p.get("ms"), m.get("rmse"), m.get("psnr"), m.get("ssim"),
                             m.get("flip"), m.get("de_mean"), m.get("de_p95"),
                             ",".join(p.get("pareto", [])) or "",
                             p.get("error") or ("" if p["finite"] else "NON-FINITE")])
            B.append(("table", ["method", "ms", "RMSE", "PSNR", "SSIM", "FLIP", "dE mean",
                                "dE p95", "Pareto on", "error"], rows))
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
    """Write report.md, report.html and results.json into ``out``; returns the paths."""
    from .sweep import dumps
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    blocks = build(results, out)
    results["headline"] = headline(results)
    write_text(out / "report.md", to_markdown(blocks))
    write_text(out / "headline.md", to_markdown(headline_blocks(results)))
    write_text(out / "report.html", to_html(blocks))
    write_text(out / "results.json", dumps(results))
    return {k: str(out / k) for k in ("report.md", "report.html", "results.json")}


# --------------------------------------------------------------------------- compare

ERR_REL, ERR_ABS, MS_REL = 0.05, 1e-4, 0.2


def _points(res):
    out = {}
    for c in res.get("cases", []):
        for p in c["points"]:
            out[(c["name"], p["method"], json.dumps(p["knobs"], sort_keys=True))] = p
    return out


def compare(a: dict, b: dict) -> list[str]:
    """Lines saying what changed from run A to run B: errors beyond 5% (and 1e-4), times beyond
    20% (timing noise), hard-case verdicts, points present in one run only."""
    lines, worse, better = [], 0, 0
    pa, pb = _points(a), _points(b)
    for key in sorted(set(pa) | set(pb)):
        name = f"{key[0]} {key[1]} {key[2]}"
        if key not in pb:
            lines.append(f"gone    {name}")
            continue
        if key not in pa:
            lines.append(f"new     {name}")
            continue
        ma, mb = pa[key].get("metrics"), pb[key].get("metrics")
        if bool(ma) != bool(mb):
            lines.append(f"{'fixed' if mb else 'BROKEN':7} {name}")
            worse += not mb
            better += bool(mb)
            continue
        if ma:
            for m in ("flip", "rmse", "de_mean"):
                x, y = ma[m], mb[m]
                if abs(y - x) > ERR_ABS and abs(y - x) > ERR_REL * max(abs(x), 1e-30):
                    tag = "better" if y < x else "WORSE"
                    worse += y > x
                    better += y < x
                    lines.append(f"{tag:7} {name}: {m} {x:.4g} -> {y:.4g}")
        ta, tb = pa[key].get("ms"), pb[key].get("ms")
        if ta and tb and abs(tb - ta) > MS_REL * ta:
            lines.append(f"{'faster' if tb < ta else 'SLOWER':7} {name}: ms {ta:.3g} -> {tb:.3g}")
    ha = {(h["case"], h["method"]): h for h in a.get("hardcases", [])}
    hb = {(h["case"], h["method"]): h for h in b.get("hardcases", [])}
    for k in sorted(set(ha) & set(hb)):
        if ha[k]["pass"] != hb[k]["pass"]:
            tag = "fixed" if hb[k]["pass"] else "BROKEN"
            worse += not hb[k]["pass"]
            better += hb[k]["pass"]
            lines.append(f"{tag:7} hard case {k[0]} {k[1]}")
    lines.append(f"summary: {better} better, {worse} worse, {len(set(pa) & set(pb))} points compared")
    return lines
