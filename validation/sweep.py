"""Accuracy against time: every method's knob grid on every case, against a converged reference.

For each case:
1. the reference (``refcache``: cached, else rendered at the suite's ``reference_spp``);
2. every available method at every point of its knob grid (the product of the suite's lists):
   ``warmup`` frames, then at least ``repeats`` timed frames (more until the median's 95 %
   interval is within ``timing_rel_ci``, up to ``max_repeats`` or ``timing_budget_s``:
   ``timing``, which says whether the criterion was met), all on this device in this run; the
   point's time is the median, its image the last frame; a realtime point's work is counted
   on one more frame (``Renderer.count_work``: device-independent); a non-finite image is
   recorded, never scored;
3. the smallest RMSE any non-reference method reaches, e_min: the reference is refined until
   its noise estimate is under ``noise_ratio`` e_min (or its spp/time caps; the result says
   which), then every point is scored again against the refined reference;
4. Pareto fronts (ms, error) and (work, error) per metric, and for each FLIP target the
   fastest point reaching it;
5. where a realtime method has a ``supersample`` option, its default setting rendered with
   one sample and with ``pixel_integration`` x ``pixel_integration`` samples per pixel (8):
   the part of its error due to pixel integration, against the same reference (a setting is
   timed once per run: the one-sample frame is the sweep's own point where it has it);
6. an oracle spot check of the reference at a few pixels (box filter by a 4x4 grid of the float64
   oracle), where the case is small enough for the oracle.
"""
from __future__ import annotations

import itertools
import json
import os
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
    """(last image, timing summary with ``all`` the ms) of one knob point: ``warmup`` frames,
    then at least ``repeats`` timed frames, more (up to ``max_repeats``; default: exactly
    ``repeats``) until the median's confidence interval is within ``rel_ci`` or ``budget_s``
    is spent (``timing.measure``; the summary says whether the criterion was met and what
    stopped the frames)."""
    img, ms, stop = timing.measure(lambda: session.frame(**knobs), warmup, max(1, repeats),
                                   max(1, repeats) if max_repeats is None else max_repeats,
                                   rel_ci, budget_s)
    return img, dict(timing.summary(ms, rel_ci=rel_ci, stop=stop), all=ms)


def score(points, ref_img, full=True):
    """Metrics of every finite point (``full=False``: RMSE only, for the convergence rule)."""
    for p in points:
        if p.get("image") is not None and p["finite"]:
            p["metrics"] = (metrics.compare(ref_img, p["image"]) if full else
                            {"rmse": metrics.rmse(ref_img, p["image"])})


def cost(p, axis: str = "ms"):
    """A point's cost on an axis: its median ms, or its counted work (Gaussian evaluations,
    ``Renderer.count_work``; None where not counted)."""
    if axis == "work":
        return (p.get("work") or {}).get("gaussian_evaluations")
    return p.get("ms")


def fronts(points, axis: str = "ms") -> dict:
    """{metric: [indices on the front]} over the finite scored points with a cost on the
    axis ("ms" or "work")."""
    idx = [i for i, p in enumerate(points) if p.get("metrics") and cost(p, axis)]
    out = {}
    for m in metrics.ERROR_METRICS:
        x = [cost(points[i], axis) for i in idx]
        err = [metrics.error_value(points[i]["metrics"], m) for i in idx]
        out[m] = [idx[k] for k in pareto.front(x, err)]
    return out


def timing_args(s: dict) -> tuple:
    """(warmup, repeats, max_repeats, rel_ci, budget_s) of the timing rule in settings ``s``."""
    return (int(s.get("warmup", 1)), int(s.get("repeats", 3)),
            int(s["max_repeats"]) if "max_repeats" in s else None,
            float(s.get("timing_rel_ci", 0.05)), float(s.get("timing_budget_s", 2.0)))


def timed_record(method, session, knobs: dict, s: dict) -> dict:
    """One setting rendered and timed by the suite's rule (``time_point``), with its counted
    work when the session counts (``work``); an exception is recorded, never raised."""
    rec = {"method": method.name, "family": method.family, "knobs": knobs,
           "label": label(method.name, knobs)}
    try:
        img, tm = time_point(session, knobs, *timing_args(s))
        rec.update(ms=tm["ms"], ms_all=tm.pop("all"), timing=tm, image=img,
                   finite=bool(np.all(np.isfinite(img))))
        if hasattr(session, "work"):
            rec["work"] = session.work(**knobs)
    except Exception as e:
        rec.update(ms=None, error=f"{type(e).__name__}: {e}", finite=False)
    return rec


def once_record(method, session, knobs: dict) -> dict:
    """One frame of a setting, not a timing (its ms is that frame's, first use included), with
    its counted work: the pixel-integration table's n x n frame, whose purpose is its error."""
    rec = {"method": method.name, "family": method.family, "knobs": knobs,
           "label": label(method.name, knobs), "once": True}
    try:
        img, ms = session.frame(**knobs)
        rec.update(ms=float(ms), image=img, finite=bool(np.all(np.isfinite(img))))
        if hasattr(session, "work"):
            rec["work"] = session.work(**knobs)
    except Exception as e:
        rec.update(ms=None, error=f"{type(e).__name__}: {e}", finite=False)
    return rec


def pixel_integration_frames(method, session, n: int, s: dict, points=()) -> list[dict]:
    """The method's default setting as is and supersampled n x n (when its renderer has a
    ``supersample`` option): what is left of its error when pixels are integrated, against the
    same box-filtered reference. [] otherwise. A setting is timed once per run: where the sweep
    has the one-sample setting among ``points`` (the same after its defaults are filled in),
    its record is reused, else it is timed by the suite's rule; the n x n setting is rendered
    once (``once_record``: its error is the point; its ms is one frame's). The n x n frame is
    skipped (and said so) when it would take longer than ``pixel_integration_budget_s``
    (estimated as n^2 one-sample frames: from the one-sample frame, or before it is rendered
    from the method's sweep points, and then neither is rendered)."""
    from .knobs import same
    if n <= 1 or "supersample" not in getattr(method, "options", lambda: set())():
        return []
    base = {k: v for k, v in method.default_knobs().items() if k != "supersample"}
    budget = float(s.get("pixel_integration_budget_s", 20))
    knobs1, knobs_n = dict(base, supersample=1), dict(base, supersample=n)
    mine = [p for p in points if p["method"] == method.name and p.get("ms")]
    done = [p for p in mine if same(method.name, p["knobs"], knobs1, method.family)]

    def skipped(knobs, ss, ms):
        return {"method": method.name, "family": method.family, "knobs": knobs, "ms": None,
                "finite": False, "supersample": ss,
                "skipped": f"{n}x{n}: about {ms * n * n / 1e3:.0f} s > {budget:g} s"}
    if done:
        one = dict(done[0], knobs=knobs1, timed_as=done[0]["label"], supersample=1)
    elif mine and float(np.median([p["ms"] for p in mine])) * n * n / 1e3 > budget:
        ms = float(np.median([p["ms"] for p in mine]))
        return [skipped(knobs1, 1, ms), skipped(knobs_n, n, ms)]
    else:
        one = dict(timed_record(method, session, knobs1, s), supersample=1)
    if one.get("ms") and one["ms"] * n * n / 1e3 > budget:
        return [one, skipped(knobs_n, n, one["ms"])]
    return [one, dict(once_record(method, session, knobs_n), supersample=n)]


def pixel_table(pixel_points) -> list[dict]:
    """Per method: its default's error, ms (with its interval) and work with one sample per
    pixel and supersampled; ``timed_as``: the sweep point whose timing the one-sample row is;
    a frame not rendered (over the budget) or failed has None and a ``note``."""
    by = {}
    for p in pixel_points:
        by.setdefault(p["method"], {})[p["supersample"]] = p
    rows = []
    for m, d in by.items():
        one, many = d.get(1), next((d[k] for k in sorted(d) if k > 1), None)
        if not (one and many):
            continue
        m1, mm = one.get("metrics") or {}, many.get("metrics") or {}
        note = "" if mm else (many.get("skipped") or many.get("error") or "not scored")
        rows.append({"method": m, "knobs": one["knobs"], "supersample": many["supersample"],
                     "flip": m1.get("flip"), "flip_ss": mm.get("flip"),
                     "rmse": m1.get("rmse"), "rmse_ss": mm.get("rmse"),
                     "ms": one.get("ms") if m1 else None, "ms_ss": many.get("ms") if mm else None,
                     "timing": one.get("timing"), "timing_ss": many.get("timing"),
                     "work": one.get("work"), "work_ss": many.get("work"),
                     "timed_as": one.get("timed_as"),
                     "note": note if m1 or one.get("skipped") != many.get("skipped") else
                     f"neither rendered: {note}"})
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


def sweep_methods(case, methods: dict, s: dict, log) -> tuple[list, list, list]:
    """(points, problems, pixel points): every method's knob grid on the case, timed
    (``timed_record``), and each realtime default's pixel-integration pair."""
    points, problems, pixel_points = [], [], []
    for mname, grid in methods.items():
        m = s["_registry"][mname]
        try:
            sess = m.open(case)
        except Exception as e:
            problems.append({"method": mname, "error": f"open: {type(e).__name__}: {e}"})
            log(f"[{case.name}] {mname}: cannot open: {e}")
            continue
        mine = [timed_record(m, sess, knobs, s) for knobs in knob_points(grid)]
        points += mine
        pixel_points += pixel_integration_frames(m, sess, int(s.get("pixel_integration", 8)),
                                                 s, mine)
        sess.close()
    return points, problems, pixel_points


def refine_reference(case, points, s, cache, reference, ref, log):
    """(reference, e_min): the reference refined until its noise is under ``noise_ratio``
    x e_min, the smallest RMSE of a realtime method (of any method where none is realtime),
    or until its spp or time caps (``RefCache.refine``)."""
    score(points, ref.image, full=False)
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
    return ref, e_min


def fastest_points(points, targets) -> tuple[dict, dict]:
    """For each FLIP target: the fastest point reaching it, and the points tied with it."""
    fastest, ties = {}, {}
    for target in targets:
        ok = [(p["ms"], i) for i, p in enumerate(points)
              if p.get("metrics") and p.get("ms") and p["metrics"]["flip"] <= target]
        fastest[str(target)] = points[min(ok)[1]]["label"] if ok else None
        ties[str(target)] = [points[i]["label"] for i in tied_with(points, min(ok)[1],
                             [i for _, i in ok])] if ok else []
    return fastest, ties


def run_case(case, methods: dict, settings: dict, cache: RefCache, reference, log=print) -> dict:
    """Sweep one case; returns its results (images kept in memory under ``image`` keys)."""
    s = {**settings, **(getattr(case, "settings", None) or {})}   # a scene's own timing knobs
    t0 = time.perf_counter()
    load0 = [round(x, 2) for x in os.getloadavg()]
    gs = case.gaussians()
    log(f"[{case.name}] {len(gs)} Gaussians, {case.camera.width}x{case.camera.height}")
    ref = cache.get(case, reference, int(s.get("reference_spp", 64)))
    log(f"[{case.name}] reference {reference.name}: {ref.spp} spp, noise {ref.noise_rmse:.2e}"
        f"{' (cached)' if ref.cached else ''}")
    check_content(case, ref.image)
    points, problems, pixel_points = sweep_methods(case, methods, s, log)
    ref, e_min = refine_reference(case, points, s, cache, reference, ref, log)
    score(points, ref.image)
    score(pixel_points, ref.image)
    f, fw = fronts(points), fronts(points, "work")
    for i, p in enumerate(points):
        p["pareto"] = [m for m, idx in f.items() if i in idx]
        p["pareto_work"] = [m for m, idx in fw.items() if i in idx]
    fastest, fastest_ties = fastest_points(points, s.get("flip_targets", [0.05, 0.1]))
    check = None
    if s.get("oracle_check", True) and not getattr(case, "lit", False):   # oracle: unlit only
        try:
            check = oracle_check(case, ref)
        except Exception as e:
            check = {"error": f"{type(e).__name__}: {e}"}
    refrec = {"renderer": reference.name, "key": ref.key, "spp": ref.spp,
              "noise_rmse": ref.noise_rmse, "noise_flip": ref.noise_flip(),
              "target_noise": ref.meta.get("target_noise"), "e_min": e_min,
              "noise_ratio": float(s.get("noise_ratio", 0.1)),
              "converged": ref.meta.get("converged"), "max_spp": int(s.get("reference_max_spp",
                                                                           4096)),
              "budget_s": float(s.get("reference_budget_s", 60)),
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
            "reference": refrec, "points": points, "fronts": f, "fronts_work": fw,
            "fastest_flip": fastest, "fastest_flip_ties": fastest_ties,
            "pixel_integration": pixel_table(pixel_points), "problems": problems,
            "seconds": time.perf_counter() - t0,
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
