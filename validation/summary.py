"""The paragraph at the top of the report: per scene, what to use at 16 ms, 33 ms and without a
time limit, and how far the best realtime image is from the reference.

A *setting* is a method with its knobs. Over a scene's views: its error is the mean of its mean
FLIP over the views where it was scored, and it fits a budget when its median ms per frame is
within the budget in every one of them (so the answer holds whichever view). Only settings
scored in every view of the scene compete.
"""
from __future__ import annotations

import math

from .figures import setting_key
from .sweep import label

BUDGETS_MS = (16.0, 33.0, math.inf)


def scene_settings(cases) -> list[dict]:
    """Settings scored in every view: method, knobs, family, mean FLIP, max and mean ms."""
    per = {}
    for c in cases:
        for p in c["points"]:
            if p.get("metrics") and p.get("ms"):
                per.setdefault(setting_key(p), []).append(p)
    out = []
    for ps in per.values():
        if len(ps) != len(cases):
            continue
        p = ps[0]
        out.append({"method": p["method"], "knobs": p["knobs"], "family": p["family"],
                    "flip": sum(q["metrics"]["flip"] for q in ps) / len(ps),
                    "ms_max": max(q["ms"] for q in ps),
                    "ms_mean": sum(q["ms"] for q in ps) / len(ps),
                    "ci_max": max(((q.get("timing") or {}).get("ci") or [q["ms"]] * 2)[1]
                                  for q in ps)})
    return out


def best_within(settings, budget_ms: float, family=None):
    """The lowest-error setting fitting the budget (ties: faster), or None."""
    ok = [s for s in settings if s["ms_max"] <= budget_ms and (family is None or
                                                              s["family"] == family)]
    return min(ok, key=lambda s: (s["flip"], s["ms_mean"])) if ok else None


def scene_summary(scene: str, cases) -> dict:
    st = scene_settings(cases)
    best = {b: best_within(st, b) for b in BUDGETS_MS}
    rt = best_within(st, math.inf, "realtime")
    ref_s = [c["reference"].get("seconds") for c in cases]
    return {"scene": scene, "views": [c["view"] for c in cases],
            "best": {("unlimited" if math.isinf(b) else f"{b:g} ms"): s for b, s in best.items()},
            "best_realtime": rt, "reference_spp": [c["reference"]["spp"] for c in cases],
            "reference_s": ref_s}


def _name(s) -> str:
    return label(s["method"], s["knobs"])


def _ms(v: float) -> str:
    return f"{v:.3g} ms" if v < 1000 else f"{v / 1000:.3g} s"


def _fig(s) -> str:
    return f"FLIP {s['flip']:.3f}, {_ms(s['ms_mean'])}"


def uncertain(s, budget_name: str) -> str:
    """Where the answer for a budget rests on a median whose 95 % interval crosses the
    budget: said, since the setting may not fit it."""
    if budget_name == "unlimited" or s is None:
        return ""
    b = float(budget_name.split()[0])
    hi = s.get("ci_max", s["ms_max"])
    return (f" (uncertain at {budget_name}: its 95 % interval reaches {_ms(hi)})"
            if hi > b else "")


def _budgets(names) -> str:
    if len(names) == len(BUDGETS_MS):
        return "at every budget"
    return " and ".join("without a time limit" if n == "unlimited" else f"within {n}"
                        for n in names)


def sentence(sm: dict) -> str:
    views = len(sm["views"])
    groups = []                                     # consecutive budgets with the same answer
    for budget, s in sm["best"].items():
        if groups and groups[-1][1] is s:
            groups[-1][0].append(budget)
        else:
            groups.append(([budget], s))
    parts = [f"{_budgets(b)}: " + (f"{_name(s)} ({_fig(s)})" if s else "no setting")
             + "".join(uncertain(s, x) for x in b) for b, s in groups]
    text = f"**{sm['scene']}** ({views} view{'s' if views > 1 else ''}): best " + \
        "; ".join(parts) + "."
    rt = sm["best_realtime"]
    if rt is not None:
        secs = [x for x in sm["reference_s"] if x]
        ref = ("the reference" if not secs else f"the reference's {secs[0]:.3g} s"
               if len(secs) == 1 else f"the references' {min(secs):.3g}-{max(secs):.3g} s")
        spp = "/".join(str(x) for x in sorted(set(sm["reference_spp"])))
        text += (f" Best realtime image: {_name(rt)}, FLIP {rt['flip']:.3f} from the reference "
                 f"at {_ms(rt['ms_mean'])} per frame (against {ref} at {spp} spp).")
    return text


def paragraph(results: dict) -> str:
    """The summary paragraph (Markdown)."""
    dev = results.get("device", {})
    scenes = {}
    for c in results.get("cases", []):
        scenes.setdefault(c["scene"], []).append(c)
    la = [c.get("load_average", {}) for c in results.get("cases", [])]
    loads = [x["start"][0] for x in la if x.get("start")] + [x["end"][0] for x in la if x.get("end")]
    load = (f"load average {min(loads):.1f}-{max(loads):.1f} on {dev.get('cores', '?')} cores "
            "during the cases" if loads else f"load average {dev.get('load_average_start', '?')}")
    head = (f"Summary ({results['suite'].get('name')} suite, {results['suite'].get('resolution')} "
            f"px; {dev.get('cpu', '?')}, OpenGL {dev.get('gl_renderer', '?')}; {load}). "
            "Best = lowest mean FLIP over the scene's views among the settings whose median "
            "frame time fits the budget in every view; times are medians on this device "
            "(a fit is marked uncertain where the median's 95 % interval crosses the budget).")
    tail = references_sentence(results.get("cases", []))
    return " ".join([head] + [sentence(scene_summary(s, cs)) for s, cs in scenes.items()]
                    + ([tail] if tail else []))


def references_sentence(cases) -> str:
    """Whether the errors above are against converged references, in one sentence."""
    bad = [c for c in cases if c["reference"].get("converged") is False]
    if not cases:
        return ""
    if not bad:
        return "Every reference converged (its noise under the target)."
    names = ", ".join(f"{c['name']} (noise {c['reference']['noise_rmse']:.2g} against "
                      f"{c['reference'].get('target_noise') or 0:.2g})" for c in bad[:4])
    more = f" and {len(bad) - 4} more" if len(bad) > 4 else ""
    return (f"Not converged: {names}{more}: there the reference's own noise is an error "
            "floor (see References).")
