"""A run as it goes: the cases finished so far, the report rebuilt after each, a progress line
per case with an estimate of what is left.

``RunState`` keeps the run's header (suite, device, versions, methods) and the stripped results
of every finished case in the plan's order (rendered in this run or taken from
``OUT/cases/`` by ``--resume``: ``store``); ``rebuild`` writes ``report.md``, ``report.html``,
``headline.md``, ``results.json`` and ``defaults.json`` from them, so a stopped run leaves a
report of the cases it finished. ``Estimate`` predicts the seconds a case takes from the cases
done in this run: the same scene's seconds per knob point where one of its views has run,
else the run's own rate, times the case's knob points.
"""
from __future__ import annotations

import time
from pathlib import Path

from . import defaults as defaults_mod
from . import report, store
from .sweep import strip_images


def _fmt_s(s: float) -> str:
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


class Estimate:
    """Seconds left of a run, from the cases it has rendered (module docstring)."""

    def __init__(self, weights: dict, scenes: dict):
        self.weights, self.scenes = weights, scenes       # case name -> knob points, scene
        self.spent = {}                                   # case name -> seconds (rendered)

    def done(self, name: str, seconds: float) -> None:
        self.spent[name] = float(seconds)

    def _rate(self, names) -> float | None:
        w = sum(self.weights[n] for n in names)
        return sum(self.spent[n] for n in names) / w if w else None

    def unseen(self, remaining) -> list:
        """The remaining cases of scenes none of whose views has run yet (their estimate is
        the run's rate per knob point, which a heavier scene exceeds)."""
        seen = {self.scenes[m] for m in self.spent}
        return [n for n in remaining if self.scenes[n] not in seen]

    def left(self, remaining) -> float | None:
        """Seconds the ``remaining`` cases should take (None before any case has run)."""
        if not self.spent:
            return None
        overall = self._rate(list(self.spent))
        total = 0.0
        for n in remaining:
            same = [m for m in self.spent if self.scenes[m] == self.scenes[n]]
            rate = self._rate(same) if same else overall
            total += rate * self.weights[n]
        return total


class RunState:
    """The finished cases of a run and its report (module docstring)."""

    def __init__(self, out, header: dict, order: list, log=print):
        self.out, self.header, self.order, self.log = out, header, list(order), log
        self.cases = {}           # name -> stripped results (what case.json holds)
        self.full = {}            # name -> results with images (cases rendered here)
        self.resumed = []
        self.hardcases = None
        self.t0 = time.perf_counter()

    def add(self, res: dict, resumed: bool = False) -> None:
        self.cases[res["name"]] = strip_images(res)
        if resumed:
            self.resumed.append(res["name"])
        else:
            self.full[res["name"]] = res

    def progress(self, name: str, est: Estimate, failed: str | None = None) -> str:
        """The line of a finished (or failed, or resumed) case: its place in the run, its
        time and the estimate of what is left."""
        k = len(self.cases) + len(self._failed())
        n = len(self.order)
        left = [c for c in self.order if c not in self.cases and c not in self._failed()]
        if failed:
            what = f"FAILED ({failed})"
        elif name in self.resumed:
            what = (f"complete in {store.folder(self.out, name)} with the same settings: "
                    "not rendered again (--resume)")
        else:
            what = f"done in {self.cases[name].get('seconds', 0):.0f} s"
        eta = est.left(left)
        new = len(est.unseen(left)) if eta is not None else 0
        rest = ("nothing left" if not left else f"{len(left)} case(s) left" +
                (f", about {_fmt_s(eta)} (from the cases done" +
                 (f"; {new} of scenes not run yet, estimated per knob point" if new else "") + ")"
                 if eta is not None else ""))
        return f"[{k}/{n}] {name}: {what}; {rest}"

    def _failed(self) -> list:
        return [p["scene"] for p in self.header["problems"]
                if p.get("scene") in self.order and "method" not in p
                and p["scene"] not in self.cases]

    def results(self, final: bool = False) -> dict:
        """The results so far: the header, the finished cases in plan order (with images
        where rendered here, when ``final``), their problems, the hard cases, the defaults."""
        res = dict(self.header)
        res["problems"] = list(self.header["problems"])
        res["cases"] = []
        for name in self.order:
            if name not in self.cases:
                continue
            c = self.full.get(name) if final and name in self.full else self.cases[name]
            res["cases"].append(c)
            res["problems"] += [{"scene": name, **p} for p in c.get("problems", [])]
        if self.hardcases is not None:
            res["hardcases"] = self.hardcases
        res["resumed"] = list(self.resumed)
        res["pending"] = [] if final else [n for n in self.order if n not in self.cases]
        res["complete"] = final
        res["seconds"] = time.perf_counter() - self.t0
        res["defaults"] = defaults_mod.compute(res)
        return res

    def rebuild(self, final: bool = False) -> dict:
        """Write the report and defaults.json from what has finished; returns the results."""
        res = self.results(final)
        out = self.out
        defaults_mod.write(res["defaults"], Path(out) / "defaults.json")
        res["paths"] = report.write(res, out)
        return res
