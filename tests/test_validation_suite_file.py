"""Suite files and `validate` arguments that are refused in one line naming the file, the key
and what was expected (exit 2, no traceback, nothing rendered)."""
import json
import textwrap
from pathlib import Path

import pytest

from mi_shellnoise.commands import cli
from validation import cases, compare

SCENES = Path(cases.__file__).parent / "scenes"


def _suite(tmp_path, body: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(textwrap.dedent(body) + textwrap.dedent(f"""
        [[scene]]
        file = "{SCENES / 'explicit.toml'}"
        """))
    return p


BAD = [
    ("[suite]\nreference_spp = -5\n", "suite.reference_spp: expected an integer in [2, "),
    ("[suite]\nrepeats = 2.5\n", "suite.repeats: expected an integer"),
    ("[suite]\ntiming_rel_ci = 0\n", "suite.timing_rel_ci: expected a finite number in (0, 1]"),
    ("[suite]\nnoise_ratio = nan\n", "suite.noise_ratio: expected a finite number"),
    ("[suite]\nrepeats = 6\nmax_repeats = 3\n", "suite.max_repeats: expected at least repeats"),
    ("[suite]\nflip_targets = [0.05, 2]\n", "suite.flip_targets: expected a list of FLIP values"),
    ("[suite]\nreference = \"mitsuba_ae\"\n", "suite.reference: expected one of"),
    ("[suite]\nhardcase = true\n", "suite.hardcase: unknown key; valid keys:"),
    ("[method.oit]\nweight = [7]\n", "method: unknown table"),
    ("[methods.oit]\nweight = [99]\n", "methods.oit.weight: expected one of 0, 7, 8, 9, 10, got 99"),
    ("[methods.oit]\nbogus = [1]\n", "methods.oit.bogus: unknown knob; valid knobs:"),
    ("[methods.oitt]\nweight = [7]\n", "methods.oitt: unknown method; valid methods:"),
    ("[methods.sorted]\ngrids = [{ ns = [-1] }]\n",
     "methods.sorted.grids[0].ns: expected an integer in [0, 256], got -1"),
    ("[methods.sorted]\nfootprint = [\"boxx\"]\n", "methods.sorted.footprint: expected one of"),
    ("[methods.mitsuba_ea]\nspp = [0]\n", "methods.mitsuba_ea.spp: expected an integer"),
    ("[methods.raymarch]\nstep_rel = []\n", "methods.raymarch.step_rel: an empty list"),
]


@pytest.mark.parametrize("body, want", BAD)
def test_bad_suite_refused_in_one_line(tmp_path, capsys, body, want):
    p = _suite(tmp_path, body)
    rc = cli.main(["validate", str(p), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"error: {p}: ") and want in err[0], err[0]
    assert not (tmp_path / "out").exists()


def test_scene_level_methods_and_settings_are_checked(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text(f'[[scene]]\nfile = "{SCENES / "explicit.toml"}"\nrepeats = -1\n')
    assert cli.main(["validate", str(p), "--list"]) == 2
    assert "scene[0].repeats: expected an integer in [1, " in capsys.readouterr().err
    p.write_text(f'[[scene]]\nfile = "{SCENES / "explicit.toml"}"\n'
                 '[scene.methods.hybrid]\nalpha_cut = [2]\n')
    assert cli.main(["validate", str(p), "--list"]) == 2
    assert "scene[0].methods.hybrid.alpha_cut: expected a number in [0, 1], got 2" in \
        capsys.readouterr().err


def test_packaged_suites_pass_their_own_checks():
    for name in ("default", "smoke", "full"):
        assert cases.load_suite(name)["scene"]


def test_compare_names_the_file_it_cannot_read(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{bad")
    assert cli.main(["validate", "--compare", str(bad), "missing"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: --compare: {bad}: not valid JSON") and "\n" not in err
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"cases": []}))
    assert cli.main(["validate", "--compare", str(good), str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"error: --compare: {tmp_path / 'missing'}: no such file or folder; "
                   "expected a run's folder or its results.json")
    assert cli.main(["validate", "--compare", str(good), str(tmp_path)]) == 2
    assert "no results.json in this folder" in capsys.readouterr().err
    (tmp_path / "list.json").write_text("[1, 2]")
    assert cli.main(["validate", "--compare", str(good), str(tmp_path / "list.json")]) == 2
    assert "not the results of a shellnoise validate run" in capsys.readouterr().err


def test_empty_output_name_is_refused(capsys):
    assert cli.main(["validate", "smoke", "-o", ""]) == 2
    assert capsys.readouterr().err.strip() == ("error: -o: an empty folder name; expected the "
                                               "report folder (-o DIR)")


def test_missing_validate_extra_is_one_line_before_any_work(tmp_path, capsys, monkeypatch):
    """After ./install.sh without extras: scikit-image (and the other scoring modules) absent."""
    import importlib.util
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name in ("skimage", "flip_evaluator")
                        else real(name, *a))
    out = tmp_path / "out"
    assert cli.main(["validate", "smoke", "-o", str(out), "--cache", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("error: shellnoise validate needs the validate extra (missing here: "
                   "scikit-image, flip-evaluator): pip install shellnoise[validate]")
    assert not out.exists() and not (tmp_path / "c").exists()


def test_compare_puts_two_devices_side_by_side():
    def run(gl, ms, work):
        p = {"method": "oit", "knobs": {"weight": 0}, "ms": ms, "metrics": {"flip": 0.02,
             "rmse": 0.01, "de_mean": 1.0}, "work": {"gaussian_evaluations": work},
             "timing": {"ci": [ms * 0.9, ms * 1.1]}}
        return {"device": {"cpu": "EPYC", "gl_renderer": gl},
                "cases": [{"name": "grass/far", "points": [p]}]}
    a, b = run("llvmpipe", 200.0, 2e6), run("NVIDIA H100", 2.0, 2e6)
    lines = compare.compare(a, b)
    text = "\n".join(lines)
    assert lines[0] == "devices: A = EPYC (? cores), OpenGL llvmpipe"
    row = next(line for line in lines if line.startswith("grass/far"))
    assert "2000000" in row and "200" in row and " 2 " in row and "0.01" in row
    assert "oit              B/A 0.01; A 100, B 1 ms/M" in text
    assert "SLOWER" not in text and "faster" not in text       # times across devices: no verdict
    b["cases"][0]["points"][0]["work"]["gaussian_evaluations"] = 3e6
    assert "work differs: B 3e+06" in "\n".join(compare.compare(a, b))
    same = compare.compare(a, run("llvmpipe", 400.0, 2e6))     # one device: a regression
    assert "SLOWER" in "\n".join(same) and not same[0].startswith("devices")
