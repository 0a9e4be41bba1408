"""Incremental GPU updates after edits give the same frame as building the edited scene anew."""
import os
import shutil

import numpy as np
import pytest

import mi_shellnoise.mitsuba  # noqa: F401  (points Dr.Jit at a usable libLLVM first)
from mi_shellnoise import scene as scene_mod
from mi_shellnoise.camera import Camera
from mi_shellnoise.viewer.camera import ViewCamera
from mi_shellnoise.viewer.edits import Document
from mi_shellnoise.viewer.paint import Brush, Surface, stroke_line

SCENES = os.path.join(os.path.dirname(__file__), "..", "validation", "scenes")
moderngl = pytest.importorskip("moderngl")


@pytest.fixture(scope="module")
def ctx():
    from realtime import context
    try:
        return context.create()
    except Exception as e:    # noqa: BLE001
        pytest.skip(f"no OpenGL 4.3 context: {e}")


@pytest.fixture
def grass(tmp_path):
    p = tmp_path / "grass.toml"
    shutil.copy(os.path.join(SCENES, "grass.toml"), p)
    return str(p)


def fresh(doc, cam, ctx, method):
    from realtime import Renderer
    sc = scene_mod.from_dict(doc.raw(), doc.path)
    r = Renderer(sc.noise(), cam, sc.background, ctx=ctx)
    img = r.render(method)
    r.release()
    return img


def test_incremental_updates_match_a_fresh_build(grass, ctx):
    from mi_shellnoise.viewer.live import Live
    doc = Document(grass)
    cam = Camera((0.0, 0.9, 1.2), (0.0, 0.0, 0.3), (0.0, 1.0, 0.0), 40.0, (64, 64))
    live = Live(doc, cam, ctx)
    assert live.last_update == "rebuilt" and live.kernels > 1000
    surf = Surface(doc.scene.load_mesh())
    steps = [
        ("kernel", lambda: doc.set_gaussian(0, colour=[0.6, 0.2, 0.1], mass=0.006)),
        ("fields", lambda: doc.set_field("bend", 5.0)),
        ("fields", lambda: doc.set_shell(seed=4, impulses_per_cell=5.0)),
        ("fields", lambda: doc.set_profile({"type": "spot", "radius": 0.25, "softness": 0.05})),
        ("rebuilt", lambda: doc.set_shell(cell_size=0.11)),
        ("kernel", lambda: doc.add_gaussian(0, offset=[0.0, 0.0, 0.01])),
    ]
    for expect, step in steps:
        step()
        assert live.sync() and live.error == "", live.error
        assert live.last_update == expect
        a, b = live.render("oit", cam), fresh(doc, cam, ctx, "oit")
        assert np.all(np.isfinite(a))
        assert np.abs(a - b).max() < 1e-5, (expect, np.abs(a - b).max())
    with doc.stroke("density", lambda: surf.initial("density", doc.scene.fields["density"])) as arr:
        stroke_line(arr, surf, [[-0.3, 0, 0.3], [0.3, 0, 0.3]], Brush("density", 0.3, 1.0, (0.0,)))
    live.sync()
    assert live.last_update == "fields"
    a, b = live.render("oit", cam), fresh(doc, cam, ctx, "oit")
    assert np.abs(a - b).max() < 1e-5
    # undo comes back to the frame before the stroke
    before = live.render("oit", cam)
    doc.undo()
    live.sync()
    assert np.abs(live.render("oit", cam) - fresh(doc, cam, ctx, "oit")).max() < 1e-5
    assert np.abs(live.render("oit", cam) - before).max() > 1e-3
    # wind animation changes the frame and stays finite
    live.set_time(0.7)
    c = live.render("oit", cam)
    assert np.all(np.isfinite(c)) and np.abs(c - before).max() > 1e-3


def test_bad_edit_keeps_last_frame(grass, ctx):
    from mi_shellnoise.viewer.live import Live
    doc = Document(grass)
    cam = Camera((0.0, 0.9, 1.2), (0.0, 0.0, 0.3), (0.0, 1.0, 0.0), 40.0, (32, 32))
    live = Live(doc, cam, ctx)
    good = live.render("instancing", cam)
    doc.set_field("density", "sqrt(x - 100)")      # valid grammar, NaN everywhere
    live.sync()
    assert "density" in live.error
    assert np.array_equal(live.render("instancing", cam), good)


def test_orbit_camera_round_trip():
    cam = Camera((3.0, 6.5, 19.0), (0.0, 4.5, 0.0), (0.0, 1.0, 0.0), 34.0, (200, 100))
    v = ViewCamera.from_camera(cam)
    c = v.camera()
    assert np.allclose(c.origin, cam.origin, atol=1e-12) and c.resolution == (200, 100)
    d0 = v.distance
    v.orbit(0.3, 10.0)                              # pitch clamps short of the pole
    assert abs(v.pitch) < np.radians(89.01) and abs(v.distance - d0) < 1e-12
    v.camera().basis()                              # never parallel to up
    eye = v.origin.copy()
    v.look(0.2, 0.1)
    assert np.allclose(v.origin, eye)
    v.fly(1.0, 0.0, 0.0)
    assert np.isclose(np.linalg.norm(v.origin - eye), 1.0)
    v.zoom(0.5)
    assert np.isclose(v.distance, d0 / 2)


def test_cli_methods_are_the_renderers():
    import argparse
    from realtime import METHODS
    from mi_shellnoise import viewer
    p = argparse.ArgumentParser()
    viewer.configure(p)
    act = next(a for a in p._actions if a.dest == "method")
    assert tuple(act.choices) == tuple(METHODS)


def test_every_shell_key_is_handled_by_the_incremental_update():
    """A key added to the scene's [shell] schema is either a cell key or a parameter key of
    the live update (never silently ignored), and the editor accepts exactly the schema's."""
    from mi_shellnoise import scene as S
    from mi_shellnoise.viewer import edits, live
    keys = S.SCHEMA["shell"] - {"kernel"}
    assert set(live.CELL_KEYS) | set(live.PARAM_KEYS) == keys
    assert not set(live.CELL_KEYS) & set(live.PARAM_KEYS)
    assert set(edits.SHELL_KEYS) == keys and set(edits.GAUSSIAN_KEYS) == S.GAUSSIAN_KEYS


def test_one_table_of_method_knobs():
    """The viewer sends each method only the knobs it takes (realtime.renderer.METHOD_KNOBS,
    which the command line checks too), and each render accepts what it is sent."""
    pytest.importorskip("imgui_bundle")
    from realtime import cli
    from realtime.renderer import METHOD_KNOBS, METHODS
    from mi_shellnoise.viewer import app
    assert cli.APPLIES is METHOD_KNOBS and set(METHOD_KNOBS) == set(METHODS)
    v = object.__new__(app.Viewer)
    v.method, v.knobs = "oit", {"ns": 2, "weight": 8, "lowpass": 0.1, "radius": 1.5, "step": 0.0}
    sent = {m: v.knobs_for(m) for m in METHODS}
    for m, k in sent.items():
        assert set(k) <= METHOD_KNOBS[m], m
    assert sent["oit"] == {"ns": 2, "weight": 8, "lowpass": 0.1}
    assert sent["instancing"]["radius"] == 1.5 and "step" not in sent["raymarch"]
    v.knobs["step"] = 0.01
    assert v.knobs_for("raymarch") == {"lowpass": 0.1, "step": 0.01}
