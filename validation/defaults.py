"""The realtime methods' defaults, recomputed from a run: each method's knee point.

For a realtime method M, the *candidates* are its settings in the run (knobs not given: the
code's defaults, as the sweep renders them; points of a suite's level-of-detail grid,
``kernels``, are the suite's, not options of a renderer, and are left out), over the cases that
scored the most of them (a heavy scene with a reduced grid drops out), kept where every one of
those cases scored them.
Per candidate: error = geometric mean of its mean FLIP over those cases; time = geometric mean
of its median ms, with the geometric mean of the cases' 95 % interval ends as its interval.

Rule (``RULE``): the knee of M's own error-vs-time front, the cheapest candidate whose error
is within ``TOLERANCE`` (10 %) of M's best candidate, a tie in time (overlapping intervals)
going to the lower error where it is lower by more than ``ERR_TIE`` (2 %), else to the faster
median (a 1 % gain does not pay for a setting measured 40 % slower). The table (``realtime/defaults.json``) keeps the candidates with
their numbers, so the choice can be checked against the rule (tests/test_realtime_defaults.py).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import pareto
from .methods import ADAPTER_KNOBS

TOLERANCE = 0.10
ERR_TIE = 0.02
METRIC = "flip"
RULE = ("knee of the method's own front: the cheapest setting whose error (geometric mean of "
        "mean FLIP over the cases) is within 10 % of the method's best setting; a tie in time "
        "(overlapping 95 % intervals of the median) goes to the lower error where it is lower by "
        "more than 2 %, else to the faster median")


def _key(knobs) -> str:
    return json.dumps(knobs, sort_keys=True)


def _gmean(x) -> float:
    return float(np.exp(np.mean(np.log(np.maximum(np.asarray(x, np.float64), 1e-300)))))


def candidates(results: dict, method: str) -> tuple[list[str], list[dict]]:
    """(cases used, candidates) of one method (module docstring)."""
    per_case = {}
    for c in results.get("cases", []):
        pts = {}
        for p in c["points"]:
            if p["method"] != method or any(k in p["knobs"] for k in ADAPTER_KNOBS):
                continue
            if p.get("metrics") and p.get("ms"):
                pts[_key(p["knobs"])] = p
        if pts:
            per_case[c["name"]] = pts
    if not per_case:
        return [], []
    keys = set().union(*per_case.values())
    most = max(len(keys & set(pts)) for pts in per_case.values())
    used = [n for n, pts in per_case.items() if len(keys & set(pts)) == most]
    keys = sorted(set.intersection(*(keys & set(per_case[n]) for n in used)))
    out = []
    for k in keys:
        ps = [per_case[n][k] for n in used]
        ci = [p.get("timing", {}).get("ci") or [p["ms"], p["ms"]] for p in ps]
        out.append({"knobs": json.loads(k),
                    "flip": _gmean([p["metrics"][METRIC] for p in ps]),
                    "ms": _gmean([p["ms"] for p in ps]),
                    "ci": [_gmean([c[0] for c in ci]), _gmean([c[1] for c in ci])]})
    return used, out


def _tie(cands):
    def tie(i, j):
        a, b = cands[i]["ci"], cands[j]["ci"]
        return a[0] <= b[1] and b[0] <= a[1]
    return tie


def choose(cands: list[dict], tol: float = TOLERANCE):
    """Index of the knee among candidates (``RULE``), or None."""
    if not cands:
        return None
    return pareto.knee([c["ms"] for c in cands], [c["flip"] for c in cands], tol, _tie(cands),
                       ERR_TIE)


def compute(results: dict) -> dict:
    """The defaults table of a run: per realtime method its candidates and chosen knobs."""
    methods = {}
    for m, st in results.get("methods", {}).items():
        if st.get("family") != "realtime" or st.get("missing"):
            continue
        used, cands = candidates(results, m)
        i = choose(cands)
        if i is None:
            continue
        front = pareto.front([c["ms"] for c in cands], [c["flip"] for c in cands])
        best = int(np.argmin([c["flip"] for c in cands]))
        methods[m] = {"default": cands[i]["knobs"], "index": i, "best": best,
                      "front": [int(k) for k in front], "cases": used, "candidates": cands}
    dev = results.get("device", {})
    return {"rule": RULE, "tolerance": TOLERANCE, "metric": METRIC,
            "suite": results.get("suite", {}).get("name"), "started": results.get("started"),
            "source": results.get("versions", {}).get("shellnoise source"),
            "device": {k: dev.get(k) for k in ("cpu", "cores", "gl_renderer", "load_average_start",
                                               "load_average")},
            "methods": methods}


def write(table: dict, path) -> str:
    """Atomic write (temp file + rename, mi_shellnoise.files) of a defaults table."""
    from mi_shellnoise.files import write_text
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return write_text(path, json.dumps(table, indent=1, allow_nan=False) + "\n")
