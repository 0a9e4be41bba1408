"""Checks of scene data, shared by every module that reads part of a scene file (``scene``,
``shot``): the one-line ``SceneError`` and the helpers that raise it, each naming the file,
the key and what was expected (the accepted range of a number)."""
from __future__ import annotations

import difflib
import math


class SceneError(ValueError):
    """A bad scene: the message names the file, the key and what was expected."""


def suggest(key, allowed):
    """' (did you mean ...?)' for a misspelt key, else the list of valid keys."""
    m = difflib.get_close_matches(key, sorted(allowed), n=1, cutoff=0.5)
    return f" (did you mean {m[0]!r}?)" if m else f"; valid keys: {', '.join(sorted(allowed))}"


def check_keys(path, where, table, allowed):
    """``table`` is a table whose keys are all ``allowed`` (an unknown key: the nearest valid
    one suggested)."""
    if not isinstance(table, dict):
        raise SceneError(f"{path}: {where}: expected a table, got {type(table).__name__}")
    for k in table:
        if k not in allowed:
            raise SceneError(f"{path}: {where}.{k}: unknown key{suggest(k, allowed)}"
                             if where else f"{path}: {k}: unknown key{suggest(k, allowed)}")


def _rng(lo, hi, lo_open=False):
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"


def require_vector(path, key, v, n=3, positive=False, allow_scalar=False, lo=-math.inf, hi=math.inf):
    """``n`` finite numbers (a scalar repeated with ``allow_scalar``), each in [lo, hi]
    (``positive``: > 0)."""
    if allow_scalar and isinstance(v, (int, float)) and not isinstance(v, bool):
        v = [v] * n
    if not isinstance(v, (list, tuple)) or len(v) != n or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise SceneError(f"{path}: {key}: expected {n} numbers, got {show(v)}")
    try:
        a = tuple(float(x) for x in v)
    except OverflowError:
        a = (math.inf,)
    if not all(math.isfinite(x) for x in a):
        raise SceneError(f"{path}: {key}: expected finite numbers"
                         f"{' in ' + _rng(lo, hi) if math.isfinite(hi) else ''}, got {show(v)}")
    if positive and not all(x > 0 for x in a):
        raise SceneError(f"{path}: {key}: expected positive numbers, got {list(v)}")
    if not all(lo <= x <= hi for x in a):
        raise SceneError(f"{path}: {key}: expected numbers in {_rng(lo, hi)}, got {list(v)}")
    return a


def require_number(path, key, v, lo=-math.inf, hi=math.inf, lo_open=False, integer=False):
    """A finite number (``integer``: an int) in [lo, hi] (``lo_open``: (lo, hi])."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SceneError(f"{path}: {key}: expected a number, got {show(v)}")
    if integer and not isinstance(v, int):
        raise SceneError(f"{path}: {key}: expected an integer, got {v!r}")
    try:
        x = float(v)
    except OverflowError:
        x = math.inf
    if not math.isfinite(x) or x < lo or x > hi or (lo_open and x == lo):
        raise SceneError(f"{path}: {key}: expected {'an integer' if integer else 'a finite number'}"
                         f" in {_rng(lo, hi, lo_open)}, got {show(v)}")
    return v



def show(v, n=60) -> str:
    """A value as an error message quotes it (at most ``n`` characters)."""
    r = repr(v)
    return r if len(r) <= n else r[:n] + "..."
