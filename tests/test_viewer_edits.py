"""The viewer's edit model: tomlkit round trip, undo/redo, validation, atomic save."""
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import mi_shellnoise.mitsuba  # noqa: F401  (libLLVM path before anything else)
from mi_shellnoise import scene as scene_mod
from mi_shellnoise.camera import Camera
from mi_shellnoise.scene import SceneError
from mi_shellnoise.viewer.edits import Document, clean

SCENES = os.path.join(os.path.dirname(__file__), "..", "validation", "scenes")


@pytest.fixture
def grass(tmp_path):
    p = tmp_path / "grass.toml"
    shutil.copy(os.path.join(SCENES, "grass.toml"), p)
    return str(p)


def comments(text):
    return [line[line.index("#"):] for line in text.splitlines() if "#" in line
            and '"' not in line.split("#")[0][-1:]]


def test_edit_save_keeps_comments_and_unedited_keys(grass):
    before = open(grass).read()
    doc = Document(grass)
    doc.set_shell(cell_size=0.12, seed=5)
    doc.set_gaussian(0, mass=0.005)
    assert doc.dirty
    doc.save()
    assert not doc.dirty
    after = open(grass).read()
    for c in comments(before):             # every comment survives, in order
        assert c in after
    assert [c for c in comments(after)] == [c for c in comments(before)]
    sc = scene_mod.load(grass)             # what every other command reads
    assert sc.shell["cell_size"] == 0.12 and sc.shell["seed"] == 5
    assert sc.shell["kernel"][0]["mass"] == 0.005
    assert sc.render["spp"] == 64 and sc.raw["scene"]["description"].startswith("flat-kernel")
    assert sc.fields["orientation"]["type"] == "wind"
    # only the edited lines differ
    diff = [(a, b) for a, b in zip(before.splitlines(), after.splitlines()) if a != b]
    assert len(diff) == 3 and len(before.splitlines()) == len(after.splitlines())


def test_undo_redo(grass):
    doc = Document(grass)
    t0 = doc.text()
    doc.set_shell(impulses_per_cell=4.0)
    t1 = doc.text()
    doc.add_gaussian(0, offset=[0.0, 0.0, 0.02])
    t2 = doc.text()
    assert len(doc.gaussians) == 2
    assert doc.undo() == "add gaussian" and doc.text() == t1
    assert doc.undo() and doc.text() == t0 and not doc.dirty
    assert doc.undo() is None
    assert doc.redo() and doc.text() == t1
    assert doc.redo() and doc.text() == t2 and len(doc.scene.kernel()) == 2
    assert doc.redo() is None
    doc.undo()
    assert doc.can_redo
    doc.set_shell(seed=3)
    assert not doc.can_redo                # a new edit drops the redo stack
    assert doc.scene.shell["impulses_per_cell"] == 4.0


def test_invalid_edits_are_rolled_back(grass):
    doc = Document(grass)
    t0 = doc.text()
    with pytest.raises(SceneError, match="cell_size"):
        doc.set_shell(cell_size=-1.0)
    with pytest.raises(SceneError, match="smallest valid cell_size"):
        doc.set_gaussian(0, scales=[0.006, 0.2, 0.0])        # reaches past its cell
    with pytest.raises(SceneError, match="scales"):
        doc.set_gaussian(0, scales=[0.0, 0.0, 0.01])          # two zero scales
    with pytest.raises(SceneError, match="seed"):
        doc.set_shell(seed=-3)
    with pytest.raises(SceneError):
        doc.remove_gaussian(0)                                # a mesh scene needs a kernel
    with pytest.raises(SceneError, match="finite"):
        doc.set_gaussian(0, mass=float("nan"))
    with pytest.raises(SceneError, match="fields.bend"):
        doc.set_field("bend", "2 * (x")                        # not an expression
    with pytest.raises(SceneError, match="profile"):
        doc.set_profile({"type": "image", "file": "missing.png"})
    assert doc.text() == t0 and not doc.can_undo and not doc.dirty


def test_kernel_and_field_edits_reach_the_noise(grass):
    doc = Document(grass)
    doc.move_gaussian(0, [0.0, 0.0, 0.02])
    doc.set_gaussian(0, rotation=[80.0, 0.0, 10.0], colour=[0.5, 0.1, 0.1], mass=0.003)
    i = doc.add_gaussian(scales=[0.004, 0.004, 0.004], mass=1e-4)
    assert i == 1
    doc.set_field("bend", 10.0)
    doc.set_field("spin", 5.0)
    doc.set_wind(strength=0.2, speed=2.0)
    doc.set_shell(height=[0.0, 0.01], bend_jitter=5.0)
    doc.set_profile({"type": "spot", "radius": 0.2, "softness": 0.05})
    k = doc.scene.kernel()
    assert len(k) == 2 and np.allclose(k.offset[0], [0, 0, 0.02])
    assert np.allclose(k.colour[0], [0.5, 0.1, 0.1])
    assert doc.scene.fields["orientation"]["strength"] == 0.2
    assert doc.scene.fields["orientation"]["gust"] == 0.4     # other wind keys kept
    assert 'profile = {type = "spot"' in doc.text()
    n = scene_mod.from_dict(doc.raw(), doc.path).noise()
    assert len(n.gaussians()) > 0 and np.all(np.isfinite(n.gaussians().mean))


def test_clean_numbers():
    assert clean(np.float32(0.1)) == 0.1 and clean([np.float32(0.3), 2]) == [0.3, 2]
    with pytest.raises(SceneError):
        clean(float("inf"))


def test_camera_edit(grass):
    doc = Document(grass)
    cam = Camera((1.0, 2.0, 3.0), (0.0, 0.1, 0.0), (0.0, 1.0, 0.0), 35.0, (64, 48))
    doc.set_camera(cam)
    c = doc.scene.camera
    assert c.origin == (1.0, 2.0, 3.0) and c.resolution == (64, 48) and c.fov_y_deg == 35.0


def test_save_crash_leaves_old_file(grass, monkeypatch):
    before = open(grass, "rb").read()
    doc = Document(grass)
    doc.set_shell(seed=9)

    def boom(*a, **k):
        raise OSError("disk full")
    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        doc.save()
    monkeypatch.undo()
    assert open(grass, "rb").read() == before
    assert os.listdir(os.path.dirname(grass)) == ["grass.toml"]     # no temporary left
    assert doc.dirty
    doc.save()
    assert scene_mod.load(grass).shell["seed"] == 9


def test_save_killed_mid_write_leaves_old_file(grass):
    """A process killed (os._exit, no cleanup) halfway through writing keeps the old file."""
    before = open(grass, "rb").read()
    code = textwrap.dedent(f"""
        import os, mi_shellnoise
        from mi_shellnoise.viewer.edits import Document
        doc = Document({grass!r})
        doc.set_shell(seed=9)
        real = os.fsync
        def die(fd):
            os.write(fd, b"garbage")
            os._exit(3)
        os.fsync = die
        doc.save()
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 3, r.stderr
    assert open(grass, "rb").read() == before
    scene_mod.load(grass)


def test_save_as_elsewhere_and_temporary_copy(tmp_path):
    src = tmp_path / "a"
    src.mkdir()
    (src / "m").mkdir()
    mesh = src / "m" / "tri.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 0 1\nf 1 3 2\n")
    (src / "s.toml").write_text(textwrap.dedent("""
        # hand-written
        [mesh]
        file = "m/tri.obj"   # relative to the scene
        [shell]
        cell_size = 0.1
        [[shell.kernel]]
        scales = [0.01, 0.01, 0.01]
        mass = 1e-4
    """))
    doc = Document(str(src / "s.toml"))
    out = tmp_path / "b" / "c"
    out.mkdir(parents=True)
    doc.save(str(out / "s.toml"))
    sc = scene_mod.load(str(out / "s.toml"))
    assert os.path.samefile(os.path.join(sc.base_dir, sc.mesh["file"]), mesh)
    assert "# relative to the scene" in (out / "s.toml").read_text()
    tmp = tmp_path / "t"
    tmp.mkdir()
    cam = Camera((0.3, 1.0, 0.3), (0.3, 0.0, 0.3), (0.0, 0.0, -1.0), 30.0, (32, 32))
    p = doc.write_temporary(str(tmp), cam)
    st = scene_mod.load(p)
    assert os.path.isabs(st.mesh["file"]) and st.camera.origin == (0.3, 1.0, 0.3)
    assert len(st.noise()) > 0


def test_a_drag_is_one_undo_entry(grass):
    doc = Document(grass)
    t0 = doc.text()
    doc.merging = True
    for m in (0.0041, 0.0042, 0.0043):
        doc.set_gaussian(0, mass=m)
    doc.end_merge()
    doc.set_gaussian(0, mass=0.005)
    assert doc.undo() and doc.scene.kernel().mass[0] == 0.0043
    assert doc.undo() and doc.text() == t0 and not doc.can_undo


def test_recovery_after_a_crash(grass):
    doc = Document(grass)
    doc.set_shell(seed=12)
    doc.paint["bend"] = np.full((81, 1), 7.0, np.float32)      # a painted field, unsaved
    assert not Document.has_recovery(grass)
    doc.write_recovery()
    before = open(grass).read()
    del doc                                                  # the session ends, unsaved
    assert Document.has_recovery(grass) and open(grass).read() == before
    rec = Document.recover(grass)
    assert rec.dirty and rec.scene.shell["seed"] == 12 and np.all(rec.paint["bend"] == 7)
    rec.save()
    assert not Document.has_recovery(grass) and not os.path.exists(rec.recovery_dir)
    sc = scene_mod.load(grass)
    assert sc.shell["seed"] == 12 and np.allclose(sc.noise().fields["bend"], np.radians(7))
