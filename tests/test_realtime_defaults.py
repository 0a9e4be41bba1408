"""The realtime defaults are the knee points of the measured table, and the renderers use them."""
import importlib
import json

import numpy as np
import pytest

from realtime import defaults
from realtime.renderer import METHODS
from validation import defaults as vdefaults, pareto


def test_table_defaults_are_its_knee_points():
    if not defaults.TABLE.is_file():
        pytest.skip("no measured table yet: shellnoise validate -o DIR --write-defaults")
    tab = defaults.table()
    assert tab.get("rule") == vdefaults.RULE
    assert set(tab["methods"]) == set(METHODS)               # every realtime method measured
    for m, t in tab["methods"].items():
        c = t["candidates"]
        assert len(c) >= 2 and t["cases"], m
        i = vdefaults.choose(c)
        assert i == t["index"] and c[i]["knobs"] == t["default"], m
        # the rule, written out independently: within 10 % of the best error, and no eligible
        # candidate is faster outside the default's timing interval
        best = min(x["flip"] for x in c)
        assert c[i]["flip"] <= (1 + tab["tolerance"]) * best
        for x in c:
            if x["flip"] <= (1 + tab["tolerance"]) * best:
                assert x["ms"] >= c[i]["ms"] or x["ci"][1] >= c[i]["ci"][0], (m, x)
        f = pareto.front([x["ms"] for x in c], [x["flip"] for x in c]).tolist()
        assert f == t["front"], m


def test_every_table_knob_is_an_option_of_its_method():
    for m in METHODS:
        fn = importlib.import_module(f"realtime.{m}").render
        assert defaults.apply(m, fn, {}) == defaults.knobs(m), m     # nothing stale dropped


def test_apply_lets_the_caller_override_and_drops_unknown(tmp_path):
    p = tmp_path / "d.json"
    p.write_text(json.dumps({"methods": {"sorted": {"default": {"lowpass": 0.0, "gone": 1}}}}))

    def render(r, timer, ns=0, lowpass=None, sort="auto"):
        pass
    assert defaults.apply("sorted", render, {}, p) == {"lowpass": 0.0}
    assert defaults.apply("sorted", render, {"lowpass": 1.0}, p) == {"lowpass": 1.0}
    assert defaults.knobs("oit", tmp_path / "none.json") == {}


def test_renderer_renders_with_the_table_defaults():
    from validation import methods
    if methods.RealtimeMethod("sorted").missing():
        pytest.skip("no OpenGL 4.3 context here")
    from mi_shellnoise.camera import Camera
    from mi_shellnoise.model.gaussian import GaussianSet
    from realtime.renderer import Renderer
    gs = GaussianSet([[0, 0, 0], [0.3, 0.1, -0.2]], [np.eye(3)] * 2,
                     [[0.3, 0.2, 0.25], [0.05, 0.05, 0.05]], [2.0, 0.5], [[1, 0.5, 0.2], [0.2, 1, 0.3]])
    r = Renderer(gs, Camera(resolution=(24, 24)), (0.1, 0.1, 0.1))
    try:
        for m in ("sorted", "oit"):
            want = defaults.knobs(m)
            img = r.render(m)
            assert r.last_stats["knobs"] == want
            assert np.array_equal(img, r.render(m, **want))
        other = {"lowpass": 1.0 if defaults.knobs("sorted").get("lowpass") != 1.0 else 0.0}
        r.render("sorted", **other)
        assert r.last_stats["knobs"]["lowpass"] == other["lowpass"]
    finally:
        r.release()


def _results():
    def pt(m, knobs, flip, ms, ci=None):
        return {"method": m, "family": "realtime", "knobs": knobs, "ms": ms, "finite": True,
                "metrics": {"flip": flip}, "timing": {"ci": ci or [0.95 * ms, 1.05 * ms]}}
    grid = [({"lp": 0.3}, 0.20, 10.0), ({"lp": 0.0}, 0.030, 11.0), ({"lp": 1.0}, 0.028, 30.0)]
    cases = [{"name": f"a/{v}", "points": [pt("x", k, f * s, ms) for k, f, ms in grid]
              + [pt("x", {"kernels": 0.5}, 0.01, 1.0)]} for v, s in (("far", 1.0), ("close", 1.2))]
    cases.append({"name": "heavy/far", "points": [pt("x", {"lp": 0.3}, 0.001, 1.0)]})
    return {"methods": {"x": {"family": "realtime", "missing": None},
                        "m": {"family": "reference", "missing": None}}, "cases": cases}


def test_compute_picks_the_knee_over_the_full_grid_cases():
    tab = vdefaults.compute(_results())
    t = tab["methods"]["x"]
    assert set(tab["methods"]) == {"x"}                       # realtime methods only
    assert t["cases"] == ["a/far", "a/close"]                  # the reduced-grid case left out
    assert len(t["candidates"]) == 3                           # the kernels grid left out
    assert t["default"] == {"lp": 0.0}                         # within 10 % of 0.028, 11 ms
    assert t["candidates"][t["best"]]["knobs"] == {"lp": 1.0}
    assert t["candidates"][t["index"]]["flip"] == pytest.approx(0.030 * np.sqrt(1.2))
