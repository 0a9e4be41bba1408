"""``shellnoise validate --compare A B``: what got better or worse between two runs.

Errors beyond 5 % (and 1e-4) of A's, times beyond 20 % and, where both runs measured the
interval of the median (``timing``), with disjoint intervals; hard-case verdicts; points present
in one run only.
"""
from __future__ import annotations

import json

ERR_REL, ERR_ABS, MS_REL = 0.05, 1e-4, 0.2


def _points(res):
    out = {}
    for c in res.get("cases", []):
        for p in c["points"]:
            out[(c["name"], p["method"], json.dumps(p["knobs"], sort_keys=True))] = p
    return out


def compare(a: dict, b: dict) -> list[str]:
    """Lines saying what changed from run A to run B: errors beyond 5% (and 1e-4), times beyond
    20% outside both runs' timing intervals (noise), hard-case verdicts, points present in one
    run only."""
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
        ia, ib = pa[key].get("timing"), pb[key].get("timing")
        within = bool(ia and ib and ia["ci"][0] <= ib["ci"][1] and ib["ci"][0] <= ia["ci"][1])
        if ta and tb and abs(tb - ta) > MS_REL * ta and not within:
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
