"""Dependencies: the Mitsuba plugin alone (``pip install shellnoise``) imports and renders
without the extras' modules (OpenGL, the GUI, plots, validation metrics, Ray); a command that
needs an extra says which in one line; the declared Mitsuba range is the tested one, and its
lower end is checked for real by a slow test in a separate venv."""
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
EXTRA_MODULES = ("moderngl", "moderngl_window", "imgui_bundle", "tomlkit", "matplotlib",
                 "colour", "skimage", "flip_evaluator", "adjustText", "ray")

BLOCK = """
import sys, importlib.abc
BLOCKED = %r
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, Block())
for m in list(sys.modules):
    if m.split(".")[0] in BLOCKED:
        del sys.modules[m]
""" % (EXTRA_MODULES,)


def run_blocked(code, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", BLOCK + code], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=600)


def test_plugin_imports_and_renders_without_the_extras(tmp_path):
    r = run_blocked("""
import mitsuba as mi
mi.set_variant("llvm_ad_rgb")
import mi_shellnoise.mitsuba
from mi_shellnoise.scene import example_scene
integ = mi.load_dict({"type": "shellnoise_ea", "filename": example_scene("explicit")})
from mi_shellnoise.mitsuba.render import render
from mi_shellnoise.camera import Camera
img = render(integ, Camera(origin=(0, 0.2, 2.5), target=(0, 0, 0), resolution=(8, 8)), 2)
assert img.max() > 0
from mi_shellnoise.commands.cli import main
assert main(["reference", "explicit", "-o", "x.png", "--resolution", "8", "8", "--spp", "1",
             "--quiet"]) == 0
bad = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
assert not bad, bad
print("ok")
""", tmp_path)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stdout + r.stderr[-3000:]
    assert (tmp_path / "x.png").stat().st_size > 0


@pytest.mark.parametrize("argv, extra", [
    (["realtime", "explicit", "-o", "x.png"], "realtime"),
    (["view", "explicit"], "viewer"),
    (["bench", "realtime"], "realtime")])
def test_a_missing_extra_is_one_line_naming_it(tmp_path, argv, extra):
    r = run_blocked(f"""
from mi_shellnoise.commands.cli import main
sys.exit(main({argv!r}))
""", tmp_path)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, (r.returncode, r.stdout, r.stderr)
    assert f"pip install shellnoise[{extra}]" in lines[0] and "Traceback" not in r.stderr


def test_core_dependencies_hold_no_extra():
    core = " ".join(PROJECT["dependencies"]).lower()
    for name in ("moderngl", "imgui", "matplotlib", "colour-science", "scikit-image", "ray",
                 "tomlkit"):
        assert name not in core, name
    extras = PROJECT["optional-dependencies"]
    assert {"realtime", "viewer", "validate", "farm", "test"} <= set(extras)
    from mi_shellnoise import extras as ex
    assert set(ex.EXTRA_OF.values()) <= set(extras)
    install = (ROOT / "install.sh").read_text()
    assert re.search(r'^extras="realtime,viewer"$', install, re.M)     # shellnoise demo's needs


def declared(name):
    spec = next(d for d in PROJECT["dependencies"] if d.lower().startswith(name))
    m = re.fullmatch(rf"{name}>=([\d.]+),<([\d.]+)", spec)
    assert m, f"{spec}: expected a range {name}>=LOW,<HIGH"
    return m.group(1), m.group(2)


def test_declared_range_is_a_range_holding_the_installed_version():
    from importlib.metadata import version
    for name in ("mitsuba", "drjit"):
        lo, hi = declared(name)
        have = tuple(int(x) for x in version(name).split(".")[:3])
        assert tuple(int(x) for x in lo.split(".")) <= have < tuple(int(x) for x in
                                                                  hi.split(".")), name


LOW_SUBSET = ["tests/test_mitsuba_twins.py", "tests/test_mitsuba_ea.py",
              "tests/test_mitsuba_traverse.py", "tests/test_mitsuba_variants.py"]


@pytest.mark.slow
def test_lowest_declared_mitsuba_passes_the_mitsuba_tests(tmp_path):
    """The declared lower ends (mitsuba, drjit) in a fresh venv beside the system's packages
    (never the system's Mitsuba), then a subset of the Mitsuba tests run in it."""
    venv = Path(os.environ.get("SHELLNOISE_LOW_VENV", tmp_path / "venv"))
    py = venv / "bin" / "python"
    pins = [f"mitsuba=={declared('mitsuba')[0]}", f"drjit=={declared('drjit')[0]}"]
    if not py.exists():
        subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)],
                       check=True)
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", *pins], capture_output=True,
                       text=True, timeout=1800)
    assert r.returncode == 0, r.stderr[-2000:]
    r = subprocess.run([str(py), "-c", "import mitsuba, drjit; print(mitsuba.__version__, "
                        "drjit.__version__)"], capture_output=True, text=True)
    assert r.stdout.split() == [p.split("==")[1] for p in pins], r.stdout + r.stderr
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([str(py), "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
                        *LOW_SUBSET], capture_output=True, text=True, cwd=ROOT, env=env,
                       timeout=3000)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
