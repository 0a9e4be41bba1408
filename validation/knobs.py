"""Settings: which knobs each method of a suite takes, their accepted values, and a setting's
full form (every knob its renderer would use, defaults filled in) so that two settings written
differently are recognised as the same one.

A suite file's knob grids (``[methods.NAME]``, ``[scene.methods.NAME]``) are checked when the
suite is loaded (``check_methods``): a method the suite names must be one the suite knows, a
knob one its renderer (or the suite's adapter) takes, a value within the range the renderer
accepts; a bad one is refused naming the file, the key and what was expected, before anything
renders.
"""
from __future__ import annotations

import inspect
import math

from .methods import ADAPTER_KNOBS, SHOT_DEFAULTS, SHOT_KNOBS

# values each knob accepts: ("int"|"num", lo, hi) closed, or ("choice", values), or ("bool",)
_SPLAT_CHOICES = {"footprint": ("box", "gauss", "depth"), "sort": ("auto", "cpu", "gpu"),
                  "msaa": (0, 4)}
_EXTRA = {"kernels": ("num", 1e-6, 1.0), "spp": ("int", 1, 1 << 20),
          "spp_grid": ("int", 1, 64), "shadow_size": ("int", 16, 4096),
          "shadow_layers": ("choice", None), "shadows": ("bool",), "shadow_deep": ("bool",),
          "env_shadows": ("int", 0, None)}
REFERENCE_KNOBS = {"spp"}            # Mitsuba adapters
ORACLE_KNOBS = {"spp_grid"}


def specs() -> dict:
    """{knob: spec} from the renderers' own limits (realtime/renderer.py RANGES, oit.WEIGHTS,
    lighting.SHADOW_LAYERS, MAX_ENV_SHADOWS) and the suite adapters' knobs."""
    out = {k: ("choice", v) for k, v in _SPLAT_CHOICES.items()} | dict(_EXTRA)
    try:
        from realtime import lighting, oit
        from realtime.renderer import FOOTPRINTS, RANGES
    except ImportError:                  # no realtime package: its knobs are not checked
        return out
    for k, (lo, hi, integer) in RANGES.items():
        out[k] = ("int" if integer else "num", lo, hi)
    out.update(weight=("choice", tuple(oit.WEIGHTS)), footprint=("choice", tuple(FOOTPRINTS)),
               shadow_layers=("choice", tuple(lighting.SHADOW_LAYERS)),
               env_shadows=("int", 0, lighting.MAX_ENV_SHADOWS))
    return out


def _expected(spec) -> str:
    kind = spec[0]
    if kind == "bool":
        return "true or false"
    if kind == "choice":
        return "one of " + ", ".join(repr(v) if isinstance(v, str) else str(v) for v in spec[1])
    lo, hi = spec[1], spec[2]
    what = "an integer" if kind == "int" else "a number"
    return f"{what} in [{lo:g}, {hi:g}]" if hi is not None else f"{what} >= {lo:g}"


def value_ok(spec, v) -> bool:
    kind = spec[0]
    if kind == "bool":
        return isinstance(v, bool)
    if kind == "choice":
        return not isinstance(v, bool) and v in spec[1] and type(v) in {type(c) for c in spec[1]}
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return False
    if kind == "int" and int(v) != v:
        return False
    return spec[1] <= v and (spec[2] is None or v <= spec[2])


def method_knobs(method) -> set | None:
    """The knob names a method of the registry takes in a suite (None: not known here)."""
    if method.family == "realtime":
        try:
            return set(method.options()) | set(ADAPTER_KNOBS) | set(SHOT_KNOBS)
        except Exception:                # the renderer cannot be imported here: unchecked
            return None
    if method.family == "reference":
        return set(REFERENCE_KNOBS)
    if method.family == "oracle":
        return set(ORACLE_KNOBS)
    return None


def _check_grid(path, key, grid, names, spec, error):
    if not isinstance(grid, dict):
        raise error(f"{path}: {key}: expected a table of knob lists, got {grid!r}")
    if "grids" in grid:
        if set(grid) != {"grids"} or not isinstance(grid["grids"], list):
            raise error(f"{path}: {key}.grids: expected a list of knob tables and nothing "
                        "beside it")
        for j, g in enumerate(grid["grids"]):
            _check_grid(path, f"{key}.grids[{j}]", g, names, spec, error)
        return
    for k, vals in grid.items():
        if names is not None and k not in names:
            raise error(f"{path}: {key}.{k}: unknown knob; valid knobs: "
                        f"{', '.join(sorted(names))}")
        for v in vals if isinstance(vals, list) else [vals]:
            if k in spec and not value_ok(spec[k], v):
                raise error(f"{path}: {key}.{k}: expected {_expected(spec[k])}, got {v!r}")
        if isinstance(vals, list) and not vals:
            raise error(f"{path}: {key}.{k}: an empty list: expected at least one value")


def check_methods(path: str, key: str, table, registry: dict, error) -> None:
    """``[methods]`` (``key``) of a suite: known methods, their knobs and values (module
    docstring); raises ``error`` with one line."""
    if table is None:
        return
    if not isinstance(table, dict):
        raise error(f"{path}: {key}: expected a table of methods, got {table!r}")
    spec = specs()
    for name, grid in table.items():
        if name not in registry:
            raise error(f"{path}: {key}.{name}: unknown method; valid methods: "
                        f"{', '.join(sorted(registry))}")
        _check_grid(path, f"{key}.{name}", grid, method_knobs(registry[name]), spec, error)


def _keyword_defaults(fn) -> dict:
    ps = list(inspect.signature(fn).parameters.values())[2:]
    return {p.name: p.default for p in ps if p.default is not inspect.Parameter.empty}


def full(method: str, knobs: dict, family: str | None = None) -> dict:
    """The setting ``knobs`` of ``method`` with every default it would render with filled in
    (a realtime method's keyword defaults, ``supersample`` 1, the adapter's ``kernels`` 1 and
    the lit shot's knobs; a Mitsuba method's ``spp`` 1): equal settings compare equal however
    they are written."""
    if family is None:
        family = "reference" if method.startswith("mitsuba") else "realtime"
    if family == "reference":
        return {"spp": 1, **knobs}
    if family != "realtime":
        return dict(knobs)
    try:
        import importlib
        code = _keyword_defaults(importlib.import_module(f"realtime.{method}").render)
    except (ImportError, AttributeError):      # not a module of realtime/ (a test's method)
        code = {}
    return {**code, "supersample": 1, "kernels": 1.0, **SHOT_DEFAULTS, **knobs}


def same(method: str, a: dict, b: dict, family: str | None = None) -> bool:
    """Two settings of one method that render the same (``full``)."""
    return full(method, a, family) == full(method, b, family)
