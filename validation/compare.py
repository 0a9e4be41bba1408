"""``shellnoise validate --compare A B``: what got better or worse between two runs, or, when
A and B ran on different devices, the two devices side by side.

Errors beyond 5 % (and 1e-4) of A's, times beyond 20 % and, where both runs measured the
interval of the median (``timing``), with disjoint intervals; hard-case verdicts; points present
in one run only. Runs on two devices (CPU or OpenGL renderer differ): times are not compared as
changes; instead every setting of both runs is listed with its counted work (which should be
the same on both: a difference means the code or the content changed) and its ms on each
device, and per method the median ratio of the two devices' ms and each device's ms per
million Gaussian evaluations (what a unit of work costs there).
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


def device_name(res: dict) -> str:
    d = res.get("device", {})
    return f"{d.get('cpu', '?')} ({d.get('cores', '?')} cores), OpenGL {d.get('gl_renderer', '?')}"


def same_device(a: dict, b: dict) -> bool:
    da, db = a.get("device", {}), b.get("device", {})
    return all(da.get(k) == db.get(k) for k in ("cpu", "gl_renderer"))


def _work(p):
    return (p.get("work") or {}).get("gaussian_evaluations")


def side_by_side(a: dict, b: dict) -> list[str]:
    """Every setting of both runs with its work and its ms on each device (module
    docstring)."""
    import statistics
    pa, pb = _points(a), _points(b)
    keys = sorted(set(pa) & set(pb))
    lines = [f"devices: A = {device_name(a)}", f"         B = {device_name(b)}",
             f"{'case':18} {'setting':44} {'work (A)':>10} {'ms A':>9} {'ms B':>9} {'B/A':>7}"]
    ratios, per_unit = {}, {}
    for k in keys:
        x, y = pa[k], pb[k]
        wa, wb = _work(x), _work(y)
        ta, tb = x.get("ms"), y.get("ms")
        setting = f"{k[1]} {k[2]}"[:44]
        r = tb / ta if ta and tb else None
        note = "" if wa == wb else f"  work differs: B {wb:.4g}" if wb else "  no work in B"
        lines.append(f"{k[0]:18} {setting:44} {wa if wa else '-':>10} "
                     f"{ta if ta is None else f'{ta:.3g}':>9} {tb if tb is None else f'{tb:.3g}':>9} "
                     f"{r if r is None else f'{r:.3g}':>7}{note}")
        if r:
            ratios.setdefault(k[1], []).append(r)
        if wa and ta and tb:
            u = per_unit.setdefault(k[1], ([], []))
            u[0].append(ta / wa * 1e6)
            u[1].append(tb / (wb or wa) * 1e6)
    lines.append("per method: median ms ratio B/A; ms per million Gaussian evaluations on A, B")
    for m in sorted(ratios):
        u = per_unit.get(m)
        lines.append(f"  {m:16} B/A {statistics.median(ratios[m]):.3g}" + (
            f"; A {statistics.median(u[0]):.3g}, B {statistics.median(u[1]):.3g} ms/M"
            if u else ""))
    return lines


def compare(a: dict, b: dict) -> list[str]:
    """Lines saying what changed from run A to run B: errors beyond 5% (and 1e-4), times beyond
    20% outside both runs' timing intervals (noise), hard-case verdicts, points present in one
    run only."""
    lines, worse, better = [], 0, 0
    pa, pb = _points(a), _points(b)
    one_device = same_device(a, b)
    if not one_device:
        lines += side_by_side(a, b)
        lines.append("changes in error (times are not compared between devices):")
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
        if one_device and ta and tb and abs(tb - ta) > MS_REL * ta and not within:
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
