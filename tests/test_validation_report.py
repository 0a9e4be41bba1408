"""Report, results.json and --compare; the suite runs with missing renderers and says so."""
import copy
import json
from pathlib import Path

import numpy as np
import pytest

from validation import cases, cli, methods, report


class OffsetMethod:
    """A 'realtime' method: the oracle's pixel-centre image plus a known offset."""

    family = "realtime"

    def __init__(self, name, offset):
        self.name, self.offset = name, offset

    def missing(self):
        return None

    def open(self, case):
        from mi_shellnoise.model import oracle
        img = oracle.render(case.gaussians(), case.camera, case.background)
        off = self.offset

        class S:
            def frame(self, gain=1.0):
                return (img + off * gain).astype(np.float32), 1.0 + gain

            def close(self):
                pass
        return S()


class Missing:
    family = "realtime"
    name = "ghost"

    def missing(self):
        return "realtime.ghost: ModuleNotFoundError: No module named 'realtime.ghost'"


def _suite(tmp_path):
    scene = Path(__file__).resolve().parents[1] / "validation" / "scenes" / "explicit.toml"
    return {"_path": str(tmp_path / "t.toml"),
            "suite": {"name": "t", "resolution": [12, 12], "warmup": 0, "repeats": 1,
                      "reference": "oracle", "reference_spp": 2, "reference_max_spp": 2,
                      "reference_budget_s": 1, "flip_targets": [0.5], "oracle_check": False},
            "methods": {"off": {"gain": [1.0, 2.0]}, "ghost": {}},
            "scene": [{"name": "explicit", "file": str(scene), "views": ["far"]},
                      {"name": "nowhere", "file": str(tmp_path / "missing.toml")}]}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("val")
    reg = {"off": OffsetMethod("off", 0.02), "ghost": Missing(), "oracle": methods.OracleMethod()}
    res = cli.run_suite(_suite(tmp), tmp / "out", tmp / "cache", hard=False, log=lambda *a: None,
                        registry=reg)
    return tmp / "out", res


def test_report_files_and_contents(run_dir):
    out, res = run_dir
    md = (out / "report.md").read_text()
    assert "MISSING: realtime.ghost" in md                      # missing renderer, said clearly
    assert "nowhere" in md                                      # missing scene file: a problem
    assert (out / "report.html").read_text().startswith("<!doctype html>")
    data = json.loads((out / "results.json").read_text())
    (case,) = data["cases"]
    assert case["name"] == "explicit/far" and len(case["points"]) == 2
    for name in ("plots/explicit_flip.png", "plots/explicit_rmse.png", case["name"].replace("/", "_")):
        assert (out / name).exists() or (out / "images" / name / "grid.png").exists()
    for img in ("grid.png", "reference.exr", "off.png", "off_flip.png"):
        assert (out / "images" / "explicit_far" / img).exists(), img
    assert data["headline"][0]["method"] == "off"


def test_known_offset_is_measured(run_dir):
    _, res = run_dir
    case = res["cases"][0]
    ref = case["reference"]
    for p in case["points"]:
        want = 0.02 * p["knobs"]["gain"]
        # reference = box-filtered oracle (2 spp, noisy); method = pixel centres + offset
        err = np.sqrt(np.mean((ref["image"].astype(float) - (p["image"] - want)) ** 2))
        assert np.sqrt(max(p["metrics"]["rmse"] ** 2, 0)) == pytest.approx(
            np.sqrt(np.mean((p["image"] - ref["image"].astype(float)) ** 2)), rel=1e-6)
        assert abs(p["metrics"]["rmse"] - want) <= err + 1e-6      # triangle inequality
    g1, g2 = case["points"]
    assert g1["metrics"]["flip"] < g2["metrics"]["flip"]
    assert case["fronts"]["flip"] == [0]                      # gain 1: faster and better
    assert case["reference"]["noise_rmse"] > 0


def test_compare_reports_better_and_worse(run_dir):
    out, res = run_dir
    a = json.loads((out / "results.json").read_text())
    same = report.compare(a, a)
    assert same[-1].startswith("summary: 0 better, 0 worse, 2 points")
    b = copy.deepcopy(a)
    p0, p1 = b["cases"][0]["points"]
    p0["metrics"]["flip"] *= 1.5
    p1["metrics"]["rmse"] *= 0.5
    p1["ms"] *= 3
    b["hardcases"] = [{"case": "empty", "method": "sorted", "pass": False}]
    a["hardcases"] = [{"case": "empty", "method": "sorted", "pass": True}]
    lines = report.compare(a, b)
    text = "\n".join(lines)
    assert "WORSE" in text and "flip" in text
    assert "better" in text and "rmse" in text
    assert "SLOWER" in text
    assert "BROKEN  hard case empty sorted" in text
    assert lines[-1].startswith("summary: 1 better, 2 worse")
    del b["cases"][0]["points"][1]
    assert any(l.startswith("gone") for l in report.compare(a, b))


def test_compare_command(run_dir, capsys):
    out, _ = run_dir
    import argparse
    p = argparse.ArgumentParser()
    cli.configure(p)
    args = p.parse_args(["--compare", str(out), str(out / "results.json")])
    assert cli.run(args) == 0
    assert "summary: 0 better, 0 worse" in capsys.readouterr().out


def test_results_json_has_no_nan_or_inf(run_dir):
    out, _ = run_dir
    json.loads((out / "results.json").read_text(),
               parse_constant=lambda c: pytest.fail(f"{c} in results.json"))


def test_views_and_suites():
    from mi_shellnoise.camera import Camera
    base = Camera((0, 1, 4), (0, 0, 0), (0, 1, 0), 40, (8, 8))
    close = cases.view_camera(base, "close", (16, 16))
    assert np.allclose(np.asarray(close.origin), 0.35 * np.array([0, 1, 4]))
    assert close.resolution == (16, 16)
    g = cases.view_camera(base, "grazing", None)
    v = np.asarray(g.origin)
    assert np.linalg.norm(v) == pytest.approx(np.linalg.norm([0, 1, 4]))
    assert np.degrees(np.arcsin(v[1] / np.linalg.norm(v))) == pytest.approx(cases.GRAZING_DEG)
    for name in ("default", "smoke", "full"):
        s = cases.load_suite(name)
        assert s["suite"]["name"] == name and s["scene"]
    with pytest.raises(FileNotFoundError, match="have: default"):
        cases.load_suite("nope")


def test_list_prints_the_plan(capsys):
    from mi_shellnoise.commands import cli as main_cli
    assert main_cli.main(["validate", "smoke", "--list"]) == 0
    out = capsys.readouterr().out
    assert "explicit/far" in out and "12 knob points in 2 cases" in out
