"""Lit cases of the validation suite: realtime lighting scored against the production path
tracer (mitsuba_path), with the shadow maps' contribution visible as a knob."""
import json

import pytest

from validation import cli as vcli
from validation import cases as cases_mod

pytest.importorskip("moderngl")
pytest.importorskip("mitsuba")

SUITE = """
[suite]
name = "lit-smoke"
resolution = [32, 32]
warmup = 0
repeats = 1
reference = "mitsuba_ea"
reference_spp = 32
reference_max_spp = 64
reference_budget_s = 2
hardcases = false
[[scene]]
name = "grass_lit"
file = "{scenes}/grass_lit.toml"
views = ["far"]
lit = true
[scene.methods.sorted]
grids = [{{ shadow_layers = [8] }}, {{ shadows = [false] }}]
[scene.methods.mitsuba_path]
spp = [1]
[[scene]]
name = "grass_lit_sun"
file = "{scenes}/grass_lit.toml"
views = ["far"]
lit = true
drop = ["environment"]
[scene.methods.sorted]
shadow_layers = [8]
"""


def test_lit_cases_are_scored_against_the_path_tracer(tmp_path):
    from pathlib import Path
    scenes = Path(cases_mod.__file__).parent / "scenes"
    p = tmp_path / "lit.toml"
    p.write_text(SUITE.format(scenes=scenes))
    suite = cases_mod.load_suite(str(p))
    res = vcli.run_suite(suite, tmp_path / "out", cache_dir=tmp_path / "cache", log=lambda *a: None)
    by = {c["name"]: c for c in res["cases"]}
    assert set(by) == {"grass_lit/far", "grass_lit_sun/far"}, res["problems"]
    full, sun = by["grass_lit/far"], by["grass_lit_sun/far"]
    assert full["reference"]["renderer"] == "mitsuba_path"
    pts = {json.dumps(q["knobs"], sort_keys=True): q for q in full["points"] if q["method"] == "sorted"}
    shadowed = pts['{"shadow_layers": 8}']["metrics"]["rmse"]
    unshadowed = pts['{"shadows": false}']["metrics"]["rmse"]
    assert shadowed < unshadowed          # the shadow maps bring the image closer
    assert any(q["method"] == "mitsuba_path" for q in full["points"])
    # the variant without the environment has its own reference (the shot is in the cache key)
    assert sun["reference"]["key"] != full["reference"]["key"]
    assert (tmp_path / "out" / "report.md").read_text().count("grass_lit_sun/far") >= 1
