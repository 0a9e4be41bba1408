"""The realtime methods' default knob values: measured, never chosen by hand.

``defaults.json`` (next to this module) is written by ``shellnoise validate --write-defaults``
(``validation/defaults.py``): for each method, its candidate settings with their error and cost
over the suite's cases, the rule that picks one of them (the knee of the method's own Pareto
front: the cheapest setting within 10 % of the method's best error) and the setting it picked.
:meth:`Renderer.render` starts from :func:`knobs` and lets the caller override any of them; a
knob the method's ``render`` does not take (a table older than the method) is left out.
"""
from __future__ import annotations

import functools
import inspect
import json
from pathlib import Path

TABLE = Path(__file__).with_name("defaults.json")


@functools.lru_cache(maxsize=4)
def _load(path: str, mtime: float) -> dict:
    return json.loads(Path(path).read_text())


def table(path=None) -> dict:
    """The whole table ({} when there is none: every method keeps its code defaults)."""
    p = Path(path or TABLE)
    if not p.is_file():
        return {}
    return _load(str(p), p.stat().st_mtime)


def knobs(method: str, path=None) -> dict:
    """The measured default knobs of ``method`` (a copy; {} when the table has none)."""
    return dict(table(path).get("methods", {}).get(method, {}).get("default", {}))


RENDERER_KNOBS = ("supersample",)      # options of Renderer.render itself, for every method


def accepted(fn) -> set:
    """Options of a method: the keyword parameters of its ``render(r, timer, **knobs)`` and
    the renderer's own (``RENDERER_KNOBS``)."""
    ps = list(inspect.signature(fn).parameters.values())[2:]
    return {p.name for p in ps if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)} | \
        set(RENDERER_KNOBS)


def apply(method: str, fn, given: dict, path=None) -> dict:
    """The knobs a frame renders with: the table's defaults that ``fn`` takes, then ``given``."""
    ok = accepted(fn)
    return {**{k: v for k, v in knobs(method, path).items() if k in ok}, **given}
