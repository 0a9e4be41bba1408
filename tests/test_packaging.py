"""Packaging: the metadata says what the code needs, every packaged folder exists, the core
finds its scenes in its own package, and a wheel installed outside the checkout runs the demo
and renders a packaged scene by name."""
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_metadata_matches_what_the_code_uses():
    proj = PYPROJECT["project"]
    assert proj["requires-python"] == ">=3.11"                      # tomllib
    uses_tomllib = [p for p in ROOT.glob("mi_shellnoise/**/*.py") if "import tomllib" in p.read_text()]
    assert uses_tomllib
    exr = next(d for d in proj["dependencies"] if d.lower().startswith("openexr"))
    assert re.fullmatch(r"OpenEXR>=3\.([3-9]|\d\d)(\.\d+)?", exr)       # OpenEXR.File: 3.3
    assert "OpenEXR.File" in (ROOT / "mi_shellnoise/imageio.py").read_text()


def test_every_package_data_pattern_matches_files():
    data = PYPROJECT["tool"]["setuptools"]["package-data"]
    for pkg, patterns in data.items():
        for pat in patterns:
            folder = (ROOT / pkg / pat).parent
            assert folder.is_dir(), f"{pkg}: {pat}: no folder {folder.relative_to(ROOT)}"
        assert any(list((ROOT / pkg).glob(p)) for p in patterns), pkg
    assert list((ROOT / "mi_shellnoise/scenes").glob("*.toml"))


def test_core_finds_its_scenes_without_the_validation_package():
    code = ("import sys; from mi_shellnoise import scene; p = scene.example_scene('fur_bunny'); "
            "assert '/mi_shellnoise/scenes/' in p.replace(chr(92), '/'), p; "
            "scene.default_scene(); assert 'validation' not in sys.modules")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    # the paths other tools name keep working in a checkout
    for f in (ROOT / "mi_shellnoise/scenes").glob("*.toml"):
        assert (ROOT / "validation/scenes" / f.name).read_bytes() == f.read_bytes()


GUARD = """
import importlib.util, sys
venv = sys.argv[1]
# nothing of the checkout: no editable-install finder, no path entry of it
sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in repr(f).lower()]
sys.path[:] = [p for p in sys.path if "__editable__" not in p]
for name in ("mi_shellnoise", "realtime", "validation"):
    assert importlib.util.find_spec(name).origin.startswith(venv), name
from mi_shellnoise.commands.cli import main
from mi_shellnoise.scene import example_scene
assert example_scene("grass").startswith(venv)
rc = main(["demo", example_scene("grass"), "--no-render", "-o", "guarded"])
bad = [m for m, mod in list(sys.modules.items()) if m.split(".")[0] in
       ("mi_shellnoise", "realtime", "validation") and getattr(mod, "__file__", None)
       and not mod.__file__.startswith(venv)]
assert rc == 0 and not bad, (rc, bad)
"""


@pytest.mark.slow
def test_wheel_installed_outside_the_checkout_runs_the_demo(tmp_path):
    """Build a wheel from a copy of the tree, install it (no dependencies: the system's) in a
    fresh venv, and run ``shellnoise demo --no-render`` from an empty folder."""
    pytest.importorskip("wheel")          # setuptools < 70 builds wheels with it
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, symlinks=True, ignore=shutil.ignore_patterns(
        ".git", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", ".venv", "out"))
    dist = tmp_path / "dist"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "-q", "-w", str(dist), str(src)], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    wheel = next(dist.glob("shellnoise-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    py, exe = venv / "bin" / "python", venv / "bin" / "shellnoise"
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index",
                        str(wheel)], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    run = tmp_path / "run"
    run.mkdir()
    r = subprocess.run([str(exe), "demo", "--no-render"], capture_output=True, text=True,
                       cwd=run, env=env, timeout=900)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    out = run / "shellnoise-demo"
    for f in ("kernels.npz", "density_slice.exr", "density_slice.png", "kernel_preview.png"):
        assert (out / f).stat().st_size > 0, f
    site = str(venv)
    r = subprocess.run([str(py), "-c", GUARD, site], capture_output=True, text=True, cwd=run,
                       env=env, timeout=900)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    # the packaged scenes by name, from a folder that holds none of them
    r = subprocess.run([str(exe), "scenes"], capture_output=True, text=True, cwd=run, env=env)
    assert r.returncode == 0 and "grass" in r.stdout and "wind-combed" in r.stdout, r.stderr
    r = subprocess.run([str(exe), "reference", "grass", "-o", "g.png", "--resolution", "16",
                        "16", "--spp", "1", "--quiet"], capture_output=True, text=True,
                       cwd=run, env=env, timeout=900)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert (run / "g.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert site in r.stderr.splitlines()[0]        # "SCENE: method ea": the wheel's file
