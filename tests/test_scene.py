"""Scene files: examples load; every bad input gives a clear error (file, key, expectation)."""
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from mi_shellnoise import scene as S
from mi_shellnoise.model import expr as E

GOOD = """
[mesh]
shape = "plane"
size = [1.0, 1.0]
[shell]
cell_size = 0.1
impulses_per_cell = 2.0
[[shell.kernel]]
offset = [0.0, 0.0, 0.02]
scales = [0.01, 0.01, 0.02]
mass = 0.001
[camera]
origin = [0.0, 1.0, 2.0]
"""


def test_examples_load_and_build():
    for name in ("explicit", "grass", "rings", "lichen"):
        sc = S.load(S.example_scene(name))
        gs = sc.noise().gaussians()
        assert len(gs) > 0 and np.all(np.isfinite(gs.mean))
        assert len(sc.content_hash()) == 16


def test_good_scene_and_python_api_same_shape():
    sc = S.loads(GOOD, "good.toml")
    assert sc.camera.origin == (0.0, 1.0, 2.0) and sc.params().cell_size == 0.1
    sc2 = S.from_dict(sc.raw, "again.toml")
    assert sc2.content_hash() == sc.content_hash()


@pytest.mark.parametrize("edit, match", [
    (("[shell]", "[shell]\ncell_sise = 0.1"), r"shell\.cell_sise: unknown key \(did you mean 'cell_size'\?\)"),
    (("[camera]", "[camera]\nfov_y = nan"), r"camera\.fov_y: expected a finite number"),
    (("origin = [0.0, 1.0, 2.0]", "origin = [0.0, inf, 2.0]"), r"camera\.origin: expected finite"),
    (("scales = [0.01, 0.01, 0.02]", "scales = [-0.01, 0.01, 0.02]"), r"shell\.kernel\[0\]\.scales: expected 0 or numbers in"),
    (("scales = [0.01, 0.01, 0.02]", "scales = [0.0, 0.0, 0.02]"), r"at most one scale may be 0"),
    (("mass = 0.001", "mass = nan"), r"shell\.kernel\[0\]\.mass: expected a finite number"),
    (("mass = 0.001", "mass = -1.0"), r"shell\.kernel\[0\]\.mass"),
    (("cell_size = 0.1", "cell_size = 0.05"), r"cell_size = 0\.05 is too small.*smallest valid cell_size is 0\.08"),
    (("impulses_per_cell = 2.0", "impulses_per_cell = 50.0"), r"shell\.impulses_per_cell: expected a finite number in"),
    (("[camera]", "[camera]\nresolution = [0, 10]"), r"camera\.resolution"),
    (("shape = \"plane\"", "shape = \"cube\""), r"mesh\.shape: expected one of"),
])
def test_bad_inputs(edit, match):
    text = GOOD.replace(*edit)
    with pytest.raises(S.SceneError, match=match) as e:
        S.loads(text, "bad.toml").noise()
    assert "bad.toml" in str(e.value)


def test_missing_and_unreadable_and_empty_mesh(tmp_path):
    for content, match in ((None, "not found"), ("garbage\n", "cannot read|no triangles|empty"),
                           ("v 0 0 0\n", "empty|no triangles|cannot read")):
        f = tmp_path / "m.obj"
        if content is not None:
            f.write_text(content)
        elif f.exists():
            f.unlink()
        p = tmp_path / "s.toml"
        p.write_text(GOOD.replace('shape = "plane"\nsize = [1.0, 1.0]', 'file = "m.obj"'))
        with pytest.raises(S.SceneError, match=match) as e:
            S.load(str(p)).noise()
        assert "m.obj" in str(e.value) and "s.toml" in str(e.value)


def test_impulse_cap_error(monkeypatch):
    from mi_shellnoise.model import impulses
    monkeypatch.setattr(impulses, "MAX_IMPULSES", 10)
    with pytest.raises(ValueError, match="cap of one generation"):
        S.loads(GOOD, "cap.toml").noise().gaussians()


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(S.SceneError, match="not valid TOML"):
        S.loads("[mesh\n", "x.toml")
    with pytest.raises(S.SceneError, match="scene file not found"):
        S.load(str(tmp_path / "none.toml"))


def test_field_errors_name_the_key():
    with pytest.raises(S.SceneError, match=r"fields\.density"):
        S.loads(GOOD + '\n[fields]\ndensity = "__import__(\'os\')"\n', "f.toml").noise()
    with pytest.raises(S.SceneError, match=r"fields\.scale: must be > 0"):
        S.loads(GOOD + '\n[fields]\nscale = "x - 10"\n', "f.toml").noise()
    with pytest.raises(S.SceneError, match=r"fields\.bend: not finite"):
        S.loads(GOOD + '\n[fields]\nbend = "1 / (x - x)"\n', "f.toml").noise()


def test_npy_fields_refuse_pickles(tmp_path):
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    shutil.copy(S.example_scene("grass"), tmp_path / "g.toml")
    text = (tmp_path / "g.toml").read_text().replace(
        'density = "clamp(0.75 + 0.25 * sin(3 * x) * cos(2 * z), 0, 1)"',
        'density = { type = "grid", file = "obj.npy", bounds = [[-2, -1, -2], [2, 1, 2]] }')
    (tmp_path / "g.toml").write_text(text)
    with pytest.raises(S.SceneError, match=r"fields\.density\.file: .*holds object values, expected numbers"):
        S.load(str(tmp_path / "g.toml")).noise()


def test_vertex_field_follows_file_vertex_order(tmp_path):
    import trimesh
    from mi_shellnoise.model import meshes
    s = meshes.sphere(1.0, 2)
    soup = trimesh.Trimesh(s.triangles.reshape(-1, 3), np.arange(3 * len(s.faces)).reshape(-1, 3),
                           process=False)
    soup.export(tmp_path / "soup.stl")
    loaded = trimesh.load(tmp_path / "soup.stl", force="mesh", process=False)
    dens = (loaded.vertices[:, 1] > 0).astype(float)      # 1 on the upper half, per file vertex
    np.save(tmp_path / "d.npy", dens)
    text = GOOD.replace('shape = "plane"\nsize = [1.0, 1.0]', 'file = "soup.stl"') + \
        '\n[fields]\ndensity = { type = "vertex", file = "d.npy" }\n'
    (tmp_path / "v.toml").write_text(text)
    sn = S.load(str(tmp_path / "v.toml")).noise()
    y = sn.cells.P[:, 1]
    assert np.all(sn.fields["density"][y > 0.3] > 0.99) and np.all(sn.fields["density"][y < -0.3] < 0.01)


@pytest.mark.parametrize("text, why", [
    ("__import__('os').system('echo pwned')", "unknown function"),
    ("x.__class__", "Attribute is not allowed"), ("(lambda: 1)()", "unknown function"),
    ("open('f')", "unknown function 'open'"), ("[1, 2]", "List is not allowed"),
    ("'a' * 10", "only numbers are allowed as constants"), ("f'{x}'", "JoinedStr is not allowed"),
    ("x if y else z", "IfExp is not allowed"), ("sin(x, y=1)", "keyword arguments"),
    ("1; 2", "cannot parse"), ("exec('1')", "unknown function 'exec'"),
    ("(" * 5000 + "x" + ")" * 5000, "longer than 1000 characters"),
    ("+".join(["x"] * 500), "too complex"), ("x" * 2000, "longer than 1000 characters"),
    ("True", "only numbers are allowed as constants, got 'True'"),
    ("None", "only numbers are allowed as constants, got 'None'"),
])
def test_hostile_expressions_rejected(text, why):
    """Each is refused for its own reason, which the message names."""
    with pytest.raises(E.ExpressionError, match=re.escape(why)):
        E.Expression(text)


def test_expressions_evaluate():
    e = E.Expression("clamp(0.5 + 0.5 * sin(2 * pi * x), 0, 1) * (y > 0)")
    v = e(x=np.array([0.25, 0.25]), y=np.array([1.0, -1.0]))
    assert v[0] == pytest.approx(1.0) and v[1] == 0.0
    assert E.Expression("smoothstep(0, 1, x)")(x=np.array([0.5]))[0] == pytest.approx(0.5)
    assert np.isinf(E.Expression("9 ** 9 ** 9")(x=np.zeros(1))[0])   # float: inf, no hang


def test_import_does_not_pick_a_variant():
    code = ("import mi_shellnoise.mitsuba, mitsuba as mi, os; print(mi.variant());"
            "print(os.environ.get('DRJIT_LIBLLVM_PATH'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    variant, lib = out.stdout.split()
    assert variant == "None"
    from mi_shellnoise.mitsuba import llvm
    assert llvm._version(lib) >= llvm.MIN_VERSION


def test_llvm_refuses_old_library(monkeypatch):
    from mi_shellnoise.mitsuba import llvm
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-15.so")
    with pytest.raises(RuntimeError, match="libllvm19"):
        llvm.require()
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH")
    monkeypatch.setattr(llvm, "candidates", lambda: [])
    with pytest.raises(RuntimeError, match="apt-get install libllvm19"):
        llvm.require()


def eval_translate(t):
    return [float(v) for v in t.strip("[]").split(",")]


def test_shell_far_from_origin_matches_origin():
    """The same plane at 1e5 units: the same impulse statistics, positions inside their cells."""
    counts = []
    for t in ("[0.0, 0.0, 0.0]", "[1.0e5, -1.0e5, 1.0e5]"):
        sc = S.loads(GOOD.replace('size = [1.0, 1.0]', f'size = [2.0, 2.0]\ntranslate = {t}'),
                     "far.toml")
        sn = sc.noise()
        imp = sn.impulses()
        cell = sn.ijk[imp.cell]
        local = imp.position - cell * sn.h
        assert np.all((local >= -1e-9) & (local <= sn.h + 1e-9))
        assert np.all(np.abs(sn.P_local) < 2 * sn.h)
        rel = np.abs(imp.position - np.array(eval_translate(t)))[:, [0, 2]]
        over = rel.max(1) > 1.0 + 1e-9      # open mesh: cut at the boundary, corners aside
        assert np.all(rel[over].min(1) > 1.0 - sn.h) and np.all(rel < 1.0 + sn.h)
        counts.append(int((~over).sum()))
    expect = 2.0 * 400           # impulses_per_cell x (2 / 0.1)^2
    assert all(abs(c - expect) < 5 * np.sqrt(expect) for c in counts), counts


def test_explicit_impulses_keep_their_identity():
    gs = S.load(S.example_scene("explicit")).noise().gaussians()
    assert len(set(gs.impulse.tolist())) == 6 and len(gs) == 8   # two blobs of 2 Gaussians
