"""Figures of the report: one error-vs-time plot per scene, one image grid per case.

The plot (:func:`pareto_plot`): mean FLIP on a log axis against ms per frame (log) with each
point's 95 % timing interval as a horizontal bar, or against the frame's counted work
(Gaussian evaluations, the realtime points: ``axis="work"``), one panel per view, one colour
per method; every point carries its number in the scene's key (the report's table of
settings) and, on the Pareto front, its settings written out; the front is drawn as a
staircase, the realtime methods' defaults in use are starred and the frame budgets (16 and 33
ms) are dashed lines. The SVG twin has each point's settings, FLIP, ms and work as a hover
title.

The grid (:func:`case_grid`): top row, the reference and each method's lowest-FLIP image;
bottom row, under the reference the FLIP map of its two independent halves (how visible its own
noise is), under each method its FLIP map against the reference, all on one colour bar.
"""
from __future__ import annotations

import html
import io
import json
import re
from pathlib import Path

import numpy as np

from mi_shellnoise import imageio
from mi_shellnoise.files import atomic_path

from . import images, metrics

METHOD_ORDER = ("instancing", "oit", "hybrid", "sorted", "raymarch", "mitsuba_ea",
                "mitsuba_volprim", "oracle")          # one colour per method in every plot
BUDGETS_MS = (16.0, 33.0)
SHORT = {"lowpass": "lp", "weight": "w", "kernels": "keep", "step_rel": "step", "radius": "r",
         "supersample": "ss", "depth_unit": "du", "alpha_cut": "acut"}


def setting_key(p) -> str:
    """A point's identity across the views of a scene: method and knobs."""
    return p["method"] + " " + json.dumps(p["knobs"], sort_keys=True)


def short_label(method: str, knobs: dict) -> str:
    """``sorted lp=0 ns=8``: the method and its knobs, abbreviated for a plot."""
    return " ".join([method] + [f"{SHORT.get(k, k)}={v:g}" if isinstance(v, (int, float))
                                else f"{SHORT.get(k, k)}={v}" for k, v in knobs.items()])


def scene_key(cases) -> dict:
    """{setting key: number} over the scene's cases, in order of first appearance."""
    out = {}
    for c in cases:
        for p in c["points"]:
            out.setdefault(setting_key(p), len(out) + 1)
    return out


def is_default(p, in_use: dict) -> bool:
    """A point rendered with its method's defaults in use, compared with every default filled
    in (``knobs.same``: ``{"weight": 0}`` is ``{"footprint": "box", "ns": 0, "weight": 0}``);
    a level-of-detail point (``kernels`` < 1) renders other content and is not."""
    from .knobs import same
    if p["method"] not in in_use or in_use[p["method"]] is None:
        return False
    return same(p["method"], p["knobs"], in_use[p["method"]], p.get("family"))


def colours(methods):
    import matplotlib.pyplot as plt
    return {m: plt.cm.tab10((METHOD_ORDER + tuple(methods)).index(m) % 10) for m in methods}


def _method_list(cases):
    present = {p["method"] for c in cases for p in c["points"]}
    return [m for m in METHOD_ORDER if m in present] + sorted(present - set(METHOD_ORDER))


AXES = {"ms": "ms per frame (median, this device; bars: 95 % interval)",
        "work": "Gaussian evaluations per frame (counted: the same on every device)"}


def x_value(p, axis: str):
    """A point's position on the plot's x axis: its median ms, or its counted work (None for
    a point without counts: the Mitsuba and oracle points on the work axis)."""
    if axis == "work":
        w = p.get("work") or {}
        return w.get("gaussian_evaluations") or None
    return p.get("ms") or None


def front_of(case, metric: str, axis: str) -> list:
    return (case.get("fronts_work", {}) if axis == "work" else case["fronts"]).get(metric, [])


def interval_bars(points, idx) -> tuple[list, list, list]:
    """(median ms, length below, length above) of the 95 % timing intervals of the points at
    ``idx``: what the ms plot draws as horizontal bars (a point without an interval: 0, 0)."""
    xs, lo, hi = [], [], []
    for i in idx:
        p = points[i]
        ci = (p.get("timing") or {}).get("ci") or [p["ms"], p["ms"]]
        xs.append(p["ms"])
        lo.append(max(p["ms"] - ci[0], 0.0))
        hi.append(max(ci[1] - p["ms"], 0.0))
    return xs, lo, hi


def draw_panel(ax, c, v: int, key: dict, col: dict, defaults: dict, metric: str, axis: str,
               gids: dict) -> list:
    """One view's points on ``ax``: each point (a star for the default in use), on the ms
    axis its 95 % interval as a horizontal bar, the front as a staircase; returns the labels
    to place. ``gids``: SVG group id -> hover text, filled in."""
    labels = []
    front = set(front_of(c, metric, axis))
    shown = [i for i, p in enumerate(c["points"]) if p.get("metrics") and x_value(p, axis)]
    for i in shown:
        p = c["points"][i]
        x, y = x_value(p, axis), max(metrics.error_value(p["metrics"], metric), 1e-6)
        k = key[setting_key(p)]
        default = is_default(p, defaults)
        if axis == "ms":
            xs, lo, hi = interval_bars(c["points"], [i])
            bar = ax.errorbar(xs, [y], xerr=[lo, hi], fmt="none", ecolor=col[p["method"]],
                              elinewidth=0.9, capsize=2, alpha=0.7, zorder=2.5)
            for art in bar.lines[2]:
                art.set_gid(f"ci{v}_{i}")
        sc = ax.scatter([x], [y], s=90 if default else 22, color=col[p["method"]],
                        marker="*" if default else "o", edgecolors="k" if default else "none",
                        linewidths=0.6, alpha=0.9, zorder=3)
        gid = f"pt{v}_{i}"
        sc.set_gid(gid)
        gids[gid] = _hover_text(p, k, default, i in front)
        labels.append((x, y, f"{k}" if i not in front else
                       f"{k} {short_label(p['method'], p['knobs'])}", i in front))
    fr = [c["points"][i] for i in front_of(c, metric, axis)]
    if fr:
        x = [x_value(p, axis) for p in fr]
        y = [max(metrics.error_value(p["metrics"], metric), 1e-6) for p in fr]
        ax.step(x, y, where="post", color="k", lw=1, label="Pareto front" if v == 0 else None,
                zorder=2)
        ax.scatter(x, y, s=60, facecolors="none", edgecolors="k", lw=0.8, zorder=2)
    return labels


def _hover_text(p, k, default, on_front) -> str:
    tm = p.get("timing") or {}
    ci = tm.get("ci")
    w = (p.get("work") or {}).get("gaussian_evaluations")
    return (f"#{k} {p['label']}: FLIP {p['metrics']['flip']:.4f}, {p['ms']:.3g} ms"
            + (f" (95% {ci[0]:.3g}-{ci[1]:.3g}, n={tm.get('n')})" if ci else "")
            + (f", {w:.3g} Gaussian evaluations" if w else "")
            + (" [default]" if default else "") + (" [front]" if on_front else ""))


def pareto_plot(scene: str, cases: list, path, defaults: dict | None = None,
                metric: str = "flip", axis: str = "ms") -> tuple[str, str]:
    """The scene's plot, one panel per view, on the ``axis`` "ms" (median ms with its
    interval) or "work" (counted Gaussian evaluations, realtime points only), saved as PNG
    at ``path``: (``path``, the SVG text with hover labels)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter
    defaults = defaults or {}
    key = scene_key(cases)
    col = colours(_method_list(cases))
    fig, axes = plt.subplots(1, len(cases), figsize=(6.2 * len(cases), 5.0), squeeze=False)
    gids = {}
    shown = {p["method"] for c in cases for p in c["points"] if x_value(p, axis)}
    for v, (ax, c) in enumerate(zip(axes[0], cases)):
        for m in [m for m in col if m in shown] if v == 0 else []:
            ax.scatter([], [], color=col[m], label=m, s=20)          # legend entries
        labels = draw_panel(ax, c, v, key, col, defaults, metric, axis, gids)
        if axis == "ms":
            for b in BUDGETS_MS:
                ax.axvline(b, color="0.5", ls="--", lw=0.8, zorder=1)
                ax.annotate(f"{b:g} ms", (b, 1), xycoords=("data", "axes fraction"),
                            xytext=(2, -10), textcoords="offset points", fontsize=7,
                            color="0.4")
        if v == 0:
            ax.scatter([], [], marker="*", s=90, color="w", edgecolors="k", label="default in use")
        ax.set_xscale("log")
        ax.set_yscale("log")
        if labels:
            place_labels(ax, labels)
        for a, lim in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
            few = np.log10(max(lim) / max(min(lim), 1e-300)) < 1.2    # under a decade: all
            a.set_major_formatter(FuncFormatter(lambda v, _: compact(v)))
            a.set_minor_formatter(FuncFormatter(
                lambda v, _, few=few: compact(v) if few or f"{v:.1e}"[0] in "25" else ""))
        ax.tick_params(which="minor", labelsize=7)
        ax.set_xlabel(AXES[axis])
        ax.set_ylabel(metrics.LABEL[metric] + " (log)")
        ax.set_title(f"{c['name']}: numbers = settings in the key", fontsize=10)
        ax.grid(True, which="both", alpha=0.25)
    handles, names = axes[0][0].get_legend_handles_labels()
    ncol = len(names) if len(cases) > 1 else 3
    rows = -(-len(names) // ncol)
    fig.legend(handles, names, loc="lower center", ncol=ncol, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.045 * rows, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    buf = io.StringIO()                          # the SVG text, in memory (no file)
    from matplotlib.backends.backend_svg import FigureCanvasSVG
    FigureCanvasSVG(fig).print_svg(buf)
    plt.close(fig)
    return str(path), _hover(buf.getvalue(), gids)


def compact(v: float) -> str:
    """A tick label or a count: ``0.02``, ``16``, ``1270``, ``250k``, ``1.23M``."""
    for div, unit in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(v) >= 10 * div or (abs(v) >= div and unit != "k"):
            return f"{v / div:.3g}{unit}"
    return f"{v:.4g}"


def place_labels(ax, labels, fontsize=6.5):
    """Annotate points; adjustText moves the labels off each other and off the points (a
    leader line where a label had to move far), front labels in black, others in grey."""
    from adjustText import adjust_text
    lo, hi = ax.get_ylim()                       # room below the front (log axis) for its labels,
    ax.set_ylim(lo / 3.0, hi * 1.4)          # and above the top points for the budget lines
    ax.figure.canvas.draw()                      # final limits, so data -> pixels is known
    fixed = list(ax.texts)                       # the budget lines' labels: kept clear
    texts, xs, ys = [], [], []
    for x, y, text, front in sorted(labels, key=lambda t: not t[3]):
        texts.append(ax.text(x, y, text, fontsize=fontsize if front else fontsize - 0.5,
                             color="k" if front else "0.35", zorder=4))
        xs.append(x)
        ys.append(y)
    if texts:
        adjust_text(texts, x=xs, y=ys, objects=fixed or None, ax=ax, expand=(1.15, 1.5),
                    force_text=(0.4, 0.8), ensure_inside_axes=True, time_lim=3.0,
                    arrowprops=dict(arrowstyle="-", color="0.6", lw=0.5), min_arrow_len=8)


def _hover(svg: str, titles: dict) -> str:
    """Insert a ``<title>`` (the browser's hover text) into each point's group; drop the XML
    prologue so that the SVG can sit inline in the HTML."""
    svg = svg[svg.index("<svg"):]

    def sub(m):
        t = titles.get(m.group(1))
        return m.group(0) + (f"<title>{html.escape(t)}</title>" if t else "")
    return re.sub(r'<g id="(pt\d+_\d+)"[^>]*>', sub, svg)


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


def case_grid(case, d: Path) -> dict:
    """Into folder ``d``: EXR/PNG of the reference and of each method's best point, their
    FLIP and colour-difference maps, the grid figure; returns {name: file name in d}."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    d = Path(d)
    ref = case["reference"]["image"]
    images.write_exr(d / "reference.exr", ref)
    images.write_png(d / "reference.png", imageio.to_srgb8(ref))
    files = {"reference": "reference.png"}
    noise = metrics.error_maps(case["reference"]["a"], case["reference"]["b"])["flip"]
    cols = [("reference", ref, f"reference\n{case['reference']['spp']} spp", noise,
             f"FLIP(A, B) {float(noise.mean()):.3f}\n(its own noise)")]
    for m, i in best_points(case).items():
        p = case["points"][i]
        images.write_exr(d / f"{m}.exr", p["image"])
        images.write_png(d / f"{m}.png", imageio.to_srgb8(p["image"]))
        em = metrics.error_maps(ref, p["image"])
        images.write_png(d / f"{m}_flip.png", imageio.heat(em["flip"], 1.0))
        images.write_png(d / f"{m}_de.png", imageio.heat(em["de"], 10.0, "inferno"))
        files[m] = f"{m}.png"
        cols.append((m, p["image"], short_label(m, p["knobs"]).replace(" ", "\n", 1)
                     + f"\n{p['ms']:.3g} ms", em["flip"],
                     f"FLIP {p['metrics']['flip']:.3f}"))
    n = len(cols)
    fig = plt.figure(figsize=(1.6 * n + 0.6, 4.0))
    gs = fig.add_gridspec(2, n + 1, width_ratios=[1] * n + [0.07], hspace=0.5, wspace=0.08)
    mappable = None
    for k, (name, img, top, fmap, bottom) in enumerate(cols):
        a0, a1 = fig.add_subplot(gs[0, k]), fig.add_subplot(gs[1, k])
        a0.imshow(imageio.to_srgb8(img), interpolation="nearest")
        a0.set_title(top, fontsize=6.5)
        mappable = a1.imshow(fmap, cmap="magma", vmin=0, vmax=1, interpolation="nearest")
        a1.set_title(bottom, fontsize=6.5)
        for a in (a0, a1):
            a.set_xticks([])
            a.set_yticks([])
    cb = fig.colorbar(mappable, cax=fig.add_subplot(gs[1, n]))
    cb.set_label("FLIP", fontsize=7)
    cb.ax.tick_params(labelsize=6)
    fig.suptitle(f"{case['name']}: reference and each method's lowest-FLIP setting (top), "
                 "FLIP error maps against the reference (bottom)", fontsize=7.5, y=1.04)
    d.mkdir(parents=True, exist_ok=True)
    with atomic_path(d / "grid.png") as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    plt.close(fig)
    files["grid"] = "grid.png"
    return files
