"""Report, results.json and --compare; the suite runs with missing renderers and says so."""
import copy
import json
from pathlib import Path

import numpy as np
import pytest

from validation import cases, cli, compare, methods, report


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
            def frame(self, gain=1.0, supersample=1):
                if supersample > 1:                   # pixels integrated: the box filter
                    box = oracle.render(case.gaussians(), case.camera, case.background,
                                        spp_grid=supersample)
                    return (box + off * gain).astype(np.float32), 1.0 + gain
                return (img + off * gain).astype(np.float32), 1.0 + gain

            def close(self):
                pass
        return S()

    def options(self):
        return {"gain", "supersample"}

    def default_knobs(self):
        return {"gain": 1.0}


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
                      "reference_budget_s": 1, "flip_targets": [0.5], "oracle_check": False,
                      "pixel_integration": 4},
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
    assert (out / "plots" / "explicit_flip.png").exists()
    assert (out / "plots" / "explicit_flip_work.png").exists() is False   # no counted work here
    for img in ("grid.png", "reference.exr", "off.png", "off_flip.png", "plot.png", "case.json"):
        assert (out / "cases" / "explicit_far" / img).exists(), img
    assert "](cases/explicit_far/grid.png)" in md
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
    same = compare.compare(a, a)
    assert same[-1].startswith("summary: 0 better, 0 worse, 2 points")
    b = copy.deepcopy(a)
    p0, p1 = b["cases"][0]["points"]
    p0["metrics"]["flip"] *= 1.5
    p1["metrics"]["rmse"] *= 0.5
    p1["ms"] *= 3
    p1["timing"]["ci"] = [3 * x for x in p1["timing"]["ci"]]
    p0["ms"] *= 1.3                                            # slower, but within its noise:
    p0["timing"]["ci"] = [p0["timing"]["ci"][0], 2 * p0["timing"]["ci"][1]]   # not reported
    b["hardcases"] = [{"case": "empty", "method": "sorted", "pass": False}]
    a["hardcases"] = [{"case": "empty", "method": "sorted", "pass": True}]
    lines = compare.compare(a, b)
    text = "\n".join(lines)
    assert "WORSE" in text and "flip" in text
    assert "better" in text and "rmse" in text
    assert "SLOWER" in text and text.count("SLOWER") == 1
    assert "BROKEN  hard case empty sorted" in text
    assert lines[-1].startswith("summary: 1 better, 2 worse")
    del b["cases"][0]["points"][1]
    assert any(l.startswith("gone") for l in compare.compare(a, b))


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


def test_summary_plot_labels_and_defaults(run_dir):
    out, res = run_dir
    md = (out / "report.md").read_text()
    first = md.split("\n\n")[1]                                # the paragraph under the title
    assert first.startswith("Summary") and "**explicit**" in first
    # gain 1 (2 ms, FLIP lower) is best at every budget; gain 2 costs 3 ms
    assert "best at every budget: off gain=1" in first
    assert "Best realtime image: off gain=1" in first
    html = (out / "report.html").read_text()
    assert "<svg" in html and "<title>#1 off gain=1.0: FLIP" in html     # hover labels
    assert "| 1 | off gain=1.0 |" in md and "| 2 | off gain=2.0 |" in md  # the plot's key
    d = json.loads((out / "defaults.json").read_text())
    assert d["methods"]["off"]["default"] == {"gain": 1.0}
    assert "Realtime defaults from this run" in md


def test_error_due_to_pixel_integration(run_dir):
    out, res = run_dir
    (row,) = res["cases"][0]["pixel_integration"]
    assert row["method"] == "off" and row["supersample"] == 4 and row["knobs"]["gain"] == 1.0
    # the method's image is pixel centres + an offset: integrating the pixels removes the
    # sampling part of the error, the offset remains
    assert row["rmse_ss"] < row["rmse"] and row["rmse_ss"] >= 0.02 * 0.5
    (p1,) = [p for p in res["cases"][0]["points"] if p["knobs"] == {"gain": 1.0}]
    assert row["flip"] == pytest.approx(p1["metrics"]["flip"])   # the same setting, 1 sample
    assert "Error due to pixel integration" in (out / "report.md").read_text()


def _ref(converged, noise=1e-3, target=5e-4, spp=1024, max_spp=1024):
    return {"converged": converged, "noise_rmse": noise, "target_noise": target, "spp": spp,
            "max_spp": max_spp, "budget_s": 5.0, "noise_flip": 0.005, "renderer": "mitsuba_ea"}


def test_converged_wording_only_when_every_reference_converged():
    from validation import summary
    ok = {"cases": [{"name": "a/far", "reference": _ref(True)},
                    {"name": "a/close", "reference": _ref(True)}]}
    assert report.references_phrase(ok) == "converged references"
    assert report.convergence_text(ok).startswith("Converged: every reference (2)")
    assert summary.references_sentence(ok["cases"]).startswith("Every reference converged")
    bad = {"cases": [{"name": "a/far", "reference": _ref(True)},
                     {"name": "a/close", "reference": _ref(False)}]}
    phrase = report.references_phrase(bad)
    assert "converged references" not in phrase and "1 of 2 converged" in phrase
    assert "not: a/close" in phrase and "error floor" in phrase
    text = report.convergence_text(bad)
    assert "**a/close**: not converged, noise 0.001 against a target of 0.0005 at 1024 spp" in text
    assert "stopped by reference_max_spp (1024)" in text and "error floor" in text
    assert "sqrt(e^2 + n^2)" in text and "a/far" not in text
    by_budget = {"cases": [{"name": "b", "reference": _ref(False, spp=256)}]}
    assert "the time budget (reference_budget_s 5 s)" in report.convergence_text(by_budget)
    s = summary.references_sentence(bad["cases"])
    assert s.startswith("Not converged: a/close (noise 0.001 against 0.0005)")
    for c in bad["cases"]:
        c["points"] = []
    blocks = report.headline_blocks(dict(bad, suite={"name": "t"}, device={},
                                         reference_renderer="mitsuba_ea"))
    assert "against converged references" not in blocks[0][1]


def _timed(label, ms, ci, met, stop, n=12):
    return {"method": label.split()[0], "knobs": {}, "label": label, "ms": ms, "finite": True,
            "timing": {"ms": ms, "ci": ci, "n": n, "coverage": 0.96, "met": met, "stop": stop,
                       "rel_half_width": (ci[1] - ci[0]) / 2 / ms, "rel_ci": 0.1}}


def test_report_says_where_the_timing_criterion_was_missed():
    res = {"suite": {"timing_rel_ci": 0.1},
           "cases": [{"name": "a/far", "points": [
               _timed("oit", 10.0, [9.5, 10.4], True, "interval"),
               _timed("sorted", 22.8, [1.2, 47.0], False, "max_repeats"),
               _timed("hybrid", 30.0, [20.0, 40.0], False, "budget", n=7)]}]}
    B = report.timing_blocks(res)
    text = B[1][1]
    assert "missed by 2 of 3 points" in text
    assert "the frame cap (max_repeats): 1" in text and "the time budget (timing_budget_s): 1" in text
    assert "read the interval, not the median" in text and "tie" in text and "uncertain" in text
    rows = B[2][2]
    assert [r[1] for r in rows] == ["sorted", "hybrid"]        # widest first, met points out
    assert rows[0][4] == "100%"
    for p in res["cases"][0]["points"]:
        p["timing"]["met"] = True
    assert "was met by every point (3)" in report.timing_blocks(res)[1][1]


def test_summary_marks_a_budget_fit_that_its_interval_crosses():
    from validation import summary
    p = _timed("sorted", 14.0, [9.0, 20.0], False, "max_repeats")
    p.update(family="realtime", metrics={"flip": 0.03})
    q = _timed("oit", 30.0, [29.0, 31.0], True, "interval")
    q.update(family="realtime", metrics={"flip": 0.02})
    cases_ = [{"name": "s/far", "view": "far", "scene": "s", "points": [p, q],
               "reference": _ref(True) | {"seconds": 1.0}}]
    text = summary.sentence(summary.scene_summary("s", cases_))
    assert "within 16 ms: sorted (FLIP 0.030, 14 ms) (uncertain at 16 ms: its 95 % interval " \
           "reaches 20 ms)" in text
    assert "oit (FLIP 0.020, 30 ms)" in text and text.count("uncertain") == 1
