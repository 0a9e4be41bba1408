"""Accuracy against time: every method's knob grid on every case, against a converged reference.

For each case:
1. the reference (``refcache``: cached, else rendered at the suite's ``reference_spp``);
2. every available method at every point of its knob grid (the product of the suite's lists):
   ``warmup`` frames, then at least ``repeats`` timed frames (more until the median's 95 %
   interval is within ``timing_rel_ci``, up to ``max_repeats`` or ``timing_budget_s``:
   ``timing``), all on this device in this run; the point's time is the median, its image the
   last frame; a non-finite image is recorded, never scored;
3. the smallest RMSE any non-reference method reaches, e_min: the reference is refined until
   its noise estimate is under ``noise_ratio`` e_min (or its spp/time caps; the result says
   which), then every point is scored again against the refined reference;
4. Pareto fronts (ms, error) per metric, and for each FLIP target the fastest point reaching it;
5. where a realtime method has a ``supersample`` option, its default setting rendered with
   one sample and with ``pixel_integration`` x ``pixel_integration`` samples per pixel (8):
   the part of its error due to pixel integration, against the same reference;
6. an oracle spot check of the reference at a few pixels (box filter by a 4x4 grid of the float64
   oracle), where the case is small enough for the oracle.
"""
from __future__ import annotations

import itertools
import json
import os
import sys
import time

import numpy as np

from . import metrics, pareto, timing
from .refcache import RefCache

ORACLE_CHECK_MAX_GAUSSIANS = 100_000     # grass, 10.8k: 1.6 s for 8 pixels x 16 rays
ORACLE_CHECK_PIXELS = 8


def knob_points(grid: dict | None) -> list[dict]:
    """Product of the knob lists, in the given order ({} -> one point with no knobs);
    ``{"grids": [g1, g2, ...]}``: the union of the products of each."""
    if not grid:
        return [{}]
    if "grids" in grid:
        return [p for g in grid["grids"] for p in knob_points(g)]
    names = list(grid)
    return [dict(zip(names, vals)) for vals in itertools.product(*(
        v if isinstance(v, list) else [v] for v in grid.values()))]


def label(method: str, knobs: dict) -> str:
    return method + ("" if not knobs else " " + " ".join(f"{k}={v}" for k, v in knobs.items()))


def time_point(session, knobs, warmup: int, repeats: int, max_repeats: int | None = None,
               rel_ci: float = 0.05, budget_s: float = 2.0):
    """(last image, median ms, all ms) of one knob point: ``warmup`` frames, then at least
    ``repeats`` timed frames, more (up to ``max_repeats``; default: exactly ``repeats``) until
    the median's confidence interval is within ``rel_ci`` or ``budget_s`` is spent
    (``timing.measure``)."""
    img, ms = timing.measure(lambda: session.frame(**knobs), warmup, max(1, repeats),
                             max(1, repeats) if max_repeats is None else max_repeats,
                             rel_ci, budget_s)
    return img, float(np.median(ms)), ms


def score(points, ref_img, full=True):
    """Metrics of every finite point (``full=False``: RMSE only, for the convergence rule)."""
    for p in points:
        if p.get("image") is not None and p["finite"]:
            p["metrics"] = (metrics.compare(ref_img, p["image"]) if full else
                            {"rmse": metrics.rmse(ref_img, p["image"])})


def fronts(points) -> dict:
    """{metric: [indices on the front]} over all finite scored points."""
    idx = [i for i, p in enumerate(points) if p.get("metrics")]
    out = {}
    for m in metrics.ERROR_METRICS:
        ms = [points[i]["ms"] for i in idx]
        err = [metrics.error_value(points[i]["metrics"], m) for i in idx]
        out[m] = [idx[k] for k in pareto.front(ms, err)]
    return out


def pixel_integration_frames(method, session, n: int, budget_s: float = 20.0) -> list[dict]:
    """The method's default setting rendered once as is and once supersampled n x n (when its
    renderer has a ``supersample`` option): what is left of its error when pixels are
    integrated, against the same box-filtered reference. [] otherwise. The n x n frame is
    skipped (and said so) when n^2 times the one-sample frame would exceed ``budget_s``."""
    if n <= 1 or "supersample" not in getattr(method, "options", lambda: set())():
        return []
    base = {k: v for k, v in method.default_knobs().items() if k != "supersample"}
    out = []
    for ss in (1, n):
        knobs = dict(base, supersample=ss)
        rec = {"method": method.name, "family": method.family, "knobs": knobs, "supersample": ss}
        est = out[0].get("ms", 0) * ss * ss / 1e3 if out and out[0].get("ms") else 0.0
        if ss > 1 and est > budget_s:
            rec.update(ms=None, finite=False, skipped=f"about {est:.0f} s > {budget_s:g} s")
            out.append(rec)
            continue
        try:
            img, ms = session.frame(**knobs)
            rec.update(ms=ms, image=img, finite=bool(np.all(np.isfinite(img))))
        except Exception as e:
            rec.update(ms=None, error=f"{type(e).__name__}: {e}", finite=False)
        out.append(rec)
    return out


def pixel_table(pixel_points) -> list[dict]:
    """Per method: its default's error with one sample per pixel and supersampled."""
    by = {}
    for p in pixel_points:
        by.setdefault(p["method"], {})[p["supersample"]] = p
    rows = []
    for m, d in by.items():
        one, many = d.get(1), next((d[k] for k in sorted(d) if k > 1), None)
        if one and many and one.get("metrics") and (many.get("skipped") or many.get("error")):
            rows.append({"method": m, "knobs": one["knobs"], "supersample": many["supersample"],
                         "flip": one["metrics"]["flip"], "flip_ss": None,
                         "rmse": one["metrics"]["rmse"], "rmse_ss": None, "ms": one["ms"],
                         "ms_ss": None, "note": many.get("skipped") or many.get("error")})
            continue
        if not (one and many and one.get("metrics") and many.get("metrics")):
            continue
        rows.append({"method": m, "knobs": one["knobs"], "supersample": many["supersample"],
                     "flip": one["metrics"]["flip"], "flip_ss": many["metrics"]["flip"],
                     "rmse": one["metrics"]["rmse"], "rmse_ss": many["metrics"]["rmse"],
                     "ms": one["ms"], "ms_ss": many["ms"]})
    return rows


def tied_with(points, i, candidates) -> list[int]:
    """The candidates (other than ``i``) whose time is a tie with point ``i``'s (overlapping
    confidence intervals of the median, ``timing.tie``)."""
    a = points[i].get("timing")
    if not a:
        return []
    return [j for j in candidates if j != i and points[j].get("timing")
            and timing.tie(a, points[j]["timing"])]


def oracle_check(case, ref, n=ORACLE_CHECK_PIXELS, grid=4, seed=0) -> dict | None:
    """Reference vs the float64 oracle (``grid``^2 box-filter samples) at ``n`` pixels that
    hold content (pixels differing from the background most), plus the reference noise there."""
    gs = case.gaussians()
    if len(gs) > ORACLE_CHECK_MAX_GAUSSIANS:
        return None
    from mi_shellnoise.model import oracle
    img = ref.image.astype(np.float64)
    dev = np.abs(img - np.asarray(case.background)).sum(-1).ravel()
    rng = np.random.default_rng(seed)
    cand = np.argsort(dev)[::-1][: max(4 * n, 1)]
    pick = rng.choice(cand, size=min(n, len(cand)), replace=False)
    W = case.camera.width
    ij = np.stack([pick % W, pick // W], -1)
    t = time.perf_counter()
    orc = oracle.render(gs, case.camera, case.background, pixels=ij, spp_grid=grid)
    r = img[ij[:, 1], ij[:, 0]]
    half = 0.5 * np.abs(ref.a[ij[:, 1], ij[:, 0]].astype(np.float64) - ref.b[ij[:, 1], ij[:, 0]])
    return {"pixels": ij.tolist(), "oracle": orc.tolist(), "reference": r.tolist(),
            "mean_abs_diff": float(np.abs(orc - r).mean()),
            "max_abs_diff": float(np.abs(orc - r).max()),
            "reference_noise_at_pixels": float(half.mean()), "grid": grid,
            "seconds": time.perf_counter() - t}


class EmptyReference(ValueError):
    """The reference shows nothing but the background: scoring against it means nothing."""


def check_content(case, ref_img) -> None:
    """Refuse to score a case whose reference is the background alone (the noise is outside
    the view, behind the camera or empty): every method would score perfectly."""
    bg = np.asarray(case.background, np.float64)
    dev = float(np.abs(np.asarray(ref_img, np.float64) - bg).max()) if np.size(ref_img) else 0.0
    if not dev > 1e-6 * max(1.0, float(bg.max())):
        raise EmptyReference(f"the reference of {case.name} shows only the background "
                             f"{bg.tolist()} (the noise is outside this view or empty): not "
                             "scored; fix the view or the scene")


def run_case(case, methods: dict, settings: dict, cache: RefCache, reference, log=print) -> dict:
    """Sweep one case; returns its results (images kept in memory under ``image`` keys)."""
    s = {**settings, **(getattr(case, "settings", None) or {})}   # a scene's own timing knobs
    t0 = time.perf_counter()
    load0 = [round(x, 2) for x in os.getloadavg()]
    gs = case.gaussians()
    log(f"[{case.name}] {len(gs)} Gaussians, {case.camera.width}x{case.camera.height}")
    from tqdm import tqdm
    bar = tqdm(total=sum(len(knob_points(g)) for g in methods.values()), unit="point",
               file=sys.stderr, leave=False, disable=not s.get("_progress"),
               desc=f"{case.name}: reference")
    ref = cache.get(case, reference, int(s.get("reference_spp", 64)))
    log(f"[{case.name}] reference {reference.name}: {ref.spp} spp, noise {ref.noise_rmse:.2e}"
        f"{' (cached)' if ref.cached else ''}")
    check_content(case, ref.image)
    points, problems, pixel_points = [], [], []
    for mname, grid in methods.items():
        m = s["_registry"][mname]
        try:
            sess = m.open(case)
        except Exception as e:
            problems.append({"method": mname, "error": f"open: {type(e).__name__}: {e}"})
            log(f"[{case.name}] {mname}: cannot open: {e}")
            continue
        bar.set_description(f"{case.name}: {mname}")
        for knobs in knob_points(grid):
            rec = {"method": mname, "family": m.family, "knobs": knobs,
                   "label": label(mname, knobs)}
            try:
                img, ms, all_ms = time_point(
                    sess, knobs, int(s.get("warmup", 1)), int(s.get("repeats", 3)),
                    int(s["max_repeats"]) if "max_repeats" in s else None,
                    float(s.get("timing_rel_ci", 0.05)), float(s.get("timing_budget_s", 2.0)))
                rec.update(ms=ms, ms_all=all_ms, timing=timing.summary(all_ms), image=img,
                           finite=bool(np.all(np.isfinite(img))))
            except Exception as e:
                rec.update(ms=None, error=f"{type(e).__name__}: {e}", finite=False)
            points.append(rec)
            bar.update(1)
        pixel_points += pixel_integration_frames(m, sess, int(s.get("pixel_integration", 8)),
                                                 float(s.get("pixel_integration_budget_s", 20)))
        sess.close()
    bar.close()
    score(points, ref.image, full=False)
    # 3. refine the reference to a tenth of the smallest error of a non-reference method
    ratio = float(s.get("noise_ratio", 0.1))
    errs = [p["metrics"]["rmse"] for p in points if p.get("metrics") and p["family"] == "realtime"]
    if not errs:
        errs = [p["metrics"]["rmse"] for p in points if p.get("metrics")]
    e_min = min(errs) if errs else None
    if e_min is not None:
        target = ratio * e_min
        if ref.noise_rmse > target:
            log(f"[{case.name}] refining reference: noise {ref.noise_rmse:.2e} -> target "
                f"{target:.2e}")
            ref = cache.refine(case, reference, ref, target, int(s.get("reference_max_spp", 4096)),
                               float(s.get("reference_budget_s", 60)))
        else:
            ref.meta.update(target_noise=target, converged=True)
    score(points, ref.image)
    score(pixel_points, ref.image)
    f = fronts(points)
    for i, p in enumerate(points):
        p["pareto"] = [m for m, idx in f.items() if i in idx]
    fastest, fastest_ties = {}, {}
    for target in s.get("flip_targets", [0.05, 0.1]):
        ok = [(p["ms"], i) for i, p in enumerate(points)
              if p.get("metrics") and p["metrics"]["flip"] <= target]
        fastest[str(target)] = points[min(ok)[1]]["label"] if ok else None
        fastest_ties[str(target)] = [points[i]["label"] for i in tied_with(points, min(ok)[1],
                                     [i for _, i in ok])] if ok else []
    check = None
    if s.get("oracle_check", True) and not getattr(case, "lit", False):   # oracle: unlit only
        try:
            check = oracle_check(case, ref)
        except Exception as e:
            check = {"error": f"{type(e).__name__}: {e}"}
    refrec = {"renderer": reference.name, "key": ref.key, "spp": ref.spp,
              "noise_rmse": ref.noise_rmse, "noise_flip": ref.noise_flip(),
              "target_noise": ref.meta.get("target_noise"), "e_min": e_min,
              "noise_ratio": ratio, "converged": ref.meta.get("converged"),
              "seconds": ref.seconds, "cached": ref.cached, "oracle_check": check,
              "image": ref.image, "a": ref.a, "b": ref.b}
    log(f"[{case.name}] done in {time.perf_counter() - t0:.1f} s; reference {ref.spp} spp, "
        f"noise {ref.noise_rmse:.2e} vs e_min {e_min if e_min is None else f'{e_min:.2e}'}")
    return {"scene": case.scene, "view": case.view, "name": case.name,
            "scene_file": case.scene_file, "description": case.description,
            "gaussians": len(gs), "resolution": [case.camera.width, case.camera.height],
            "camera": {"origin": list(map(float, case.camera.origin)),
                       "target": list(map(float, case.camera.target)),
                       "fov_y": float(case.camera.fov_y_deg)},
            "reference": refrec, "points": points, "fronts": f, "fastest_flip": fastest,
            "fastest_flip_ties": fastest_ties, "pixel_integration": pixel_table(pixel_points),
            "problems": problems, "seconds": time.perf_counter() - t0,
            "load_average": {"start": load0, "end": [round(x, 2) for x in os.getloadavg()]}}


def strip_images(obj):
    """A JSON-ready copy without numpy images."""
    if isinstance(obj, dict):
        return {k: strip_images(v) for k, v in obj.items() if not isinstance(v, np.ndarray)}
    if isinstance(obj, list):
        return [strip_images(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


def dumps(obj) -> str:
    return json.dumps(strip_images(obj), indent=1, allow_nan=False)
