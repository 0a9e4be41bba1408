"""A stopped run keeps every finished case (OUT/cases/CASE/, written whole) and a report of
them; ``--resume`` takes those cases instead of rendering them again and finishes the report."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from validation import methods, progress, store

ROOT = Path(__file__).resolve().parents[1]


def _need(*names):
    reg = methods.registry()
    for n in names:
        if reg[n].missing():
            pytest.skip(f"{n} missing here: {reg[n].missing()}")


def test_killed_run_keeps_its_first_case_and_resume_does_not_render_it(tmp_path, capsys):
    _need("sorted", "mitsuba_ea")
    out, cache = tmp_path / "out", tmp_path / "cache"
    cmd = [sys.executable, "-m", "mi_shellnoise", "validate", "smoke", "-o", str(out),
           "--cache", str(cache), "--methods", "sorted", "mitsuba_ea"]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    first = out / "cases" / "explicit_far" / "case.json"
    t0 = time.process_time()
    try:
        while proc.poll() is None and not (first.exists() and (out / "report.md").exists()):
            time.sleep(0.05)
            assert time.process_time() - t0 < 20          # the polling itself stays cheap
        os.killpg(proc.pid, signal.SIGKILL)               # killed after its first case
    finally:
        proc.wait(timeout=60)
    assert first.exists(), proc.stdout.read()
    kept = first.read_bytes()
    data = json.loads(kept)
    assert data["name"] == "explicit/far" and data["settings_hash"]
    case_dir = first.parent
    for f in ("grid.png", "reference.exr", "sorted.png", "plot.png"):
        assert (case_dir / f).exists(), f
    assert {p["method"] for p in data["points"]} == {"sorted", "mitsuba_ea"}
    assert all(p.get("work") for p in data["points"] if p["method"] == "sorted")
    if not (out / "cases" / "explicit_close").exists():   # the kill came before the second
        md = (out / "report.md").read_text()
        assert "Partial report" in md and "(explicit/close still to run)" in md
        assert "](cases/explicit_far/plot.png)" in md      # the case's own plot meanwhile
    # resumed: the first case is taken as it is, the rest rendered, the report whole
    from mi_shellnoise.commands import cli
    assert cli.main(["validate", "smoke", "-o", str(out), "--cache", str(cache), "--methods",
                     "sorted", "mitsuba_ea", "--resume"]) == 0
    log = capsys.readouterr().out
    assert "[1/2] explicit/far: complete in" in log and "not rendered again" in log
    assert "[explicit/far]" not in log                    # no line of a render of that case
    assert first.read_bytes() == kept                     # the folder was not written again
    res = json.loads((out / "results.json").read_text())
    assert [c["name"] for c in res["cases"]] == ["explicit/far", "explicit/close"]
    assert res["resumed"] == ["explicit/far"] and res["complete"] is True
    assert res["cases"][0]["points"] == data["points"]
    md = (out / "report.md").read_text()
    assert "Partial report" not in md and "Resumed: 1 case(s)" in md
    assert "](plots/explicit_flip.png)" in md and "](plots/explicit_flip_work.png)" in md
    assert not list((out / "cases").glob(".*"))          # no temporary folder left


def test_resume_renders_a_case_whose_settings_changed(tmp_path):
    """The settings hash: a changed knob grid, timing setting or device is not the same case."""
    from validation import cases
    case = cases.suite_cases(cases.load_suite("smoke"))[0][0]
    run = {"source": "abc", "device": {"cpu": "x", "cores": 2, "gl_renderer": "llvmpipe"}}
    base = store.case_settings(case, {"sorted": {}}, {"repeats": 3}, "mitsuba_ea", run)
    res = {"name": case.name, "points": [], "problems": []}
    store.write_case(tmp_path, res, base, None)
    assert store.complete(tmp_path, case.name, base)["name"] == case.name
    for other in (store.case_settings(case, {"sorted": {"ns": [8]}}, {"repeats": 3},
                                      "mitsuba_ea", run),
                  store.case_settings(case, {"sorted": {}}, {"repeats": 4}, "mitsuba_ea", run),
                  store.case_settings(case, {"sorted": {}}, {"repeats": 3}, "mitsuba_ea",
                                      dict(run, device=dict(run["device"], gl_renderer="GPU")))):
        assert store.complete(tmp_path, case.name, other) is None
    # written again: whole, the old folder replaced, no temporary folder left
    res["points"] = [{"x": 1}]
    store.write_case(tmp_path, res, base, None)
    assert store.load_case(tmp_path, case.name)["points"] == [{"x": 1}]
    assert [p.name for p in (tmp_path / "cases").iterdir()] == ["explicit_far"]


def test_stale_temporary_case_folders_are_removed(tmp_path):
    d = tmp_path / "cases"
    d.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    host = store._tag().split("-")[0]
    stale = d / f".grass_far.{host}-{dead.pid}.abc"
    live = d / f".grass_close.{host}-{os.getpid()}.abc"
    stale.mkdir()
    live.mkdir()
    assert store.clean_stale(tmp_path) == [str(stale)]
    assert live.exists() and not stale.exists()


def test_progress_line_estimates_what_is_left():
    est = progress.Estimate({"a/far": 4, "a/close": 4, "b/far": 8}, {"a/far": "a", "a/close": "a",
                                                                      "b/far": "b"})
    assert est.left(["a/close"]) is None                 # nothing measured yet
    est.done("a/far", 20.0)
    assert est.left(["a/close"]) == pytest.approx(20.0)  # the same scene: 5 s per point
    assert est.left(["a/close", "b/far"]) == pytest.approx(60.0)
    header = {"problems": []}
    st = progress.RunState("/nowhere", header, ["a/far", "a/close", "b/far"], log=None)
    st.add({"name": "a/far", "seconds": 20.0, "points": [], "problems": []})
    line = st.progress("a/far", est)
    assert line == ("[1/3] a/far: done in 20 s; 2 case(s) left, about 60 s (from the cases "
                    "done; 1 of scenes not run yet, estimated per knob point)")
