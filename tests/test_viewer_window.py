"""The scripted run of the real viewer window under Xvfb (Debian's xvfb package, llvmpipe).

The script opens a scene, edits it through the functions the UI calls (kernel, shell, fields,
wind, camera, painting at frame pixels, undo/redo), checks the unsaved-changes prompt, saves,
reloads and takes a screenshot; the test compares the screenshot with a headless render
(EGL) of the saved scene, and the window's pixels with the screenshot.
"""
import json
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import mi_shellnoise.mitsuba  # noqa: F401  (points Dr.Jit at a usable libLLVM first)
from mi_shellnoise import imageio
from mi_shellnoise import scene as scene_mod

SCENES = os.path.join(os.path.dirname(__file__), "..", "validation", "scenes")

SCRIPT = textwrap.dedent('''
    import json
    def run(viewer):
        out = {}
        yield
        doc = viewer.doc
        out["first_frame"] = viewer.frame is not None
        # mouse events through the window's handlers: orbit, then a colour stroke
        app, left = viewer.app, viewer.wnd.mouse.left
        name, x0, y0, w, h = viewer.layout()[0]
        cx, cy = x0 + w // 2, y0 + (3 * h) // 4
        app.ui.mouse_position_event(cx, cy, 0, 0)
        yield
        yaw = viewer.view.yaw
        viewer.interactive_scale = 0.5
        app.on_press(cx, cy, left)
        app.on_drag(cx + 10, cy, 10, 0)
        yield                                  # a frame while dragging: half resolution
        out["drag_frame"] = list(viewer.frame.shape[:2])
        app.on_release(cx + 10, cy, left)
        yield                                  # and the full one when it ends
        out["after_drag_frame"] = list(viewer.frame.shape[:2])
        viewer.interactive_scale = 1.0
        out["orbited"] = viewer.view.yaw != yaw
        viewer.paint_mode = True
        viewer.brush.field, viewer.brush.value, viewer.brush.radius = "colour", (1.0, 0.2, 0.1), 0.6
        yield                                  # a frame with the brush cursor drawn
        out["cursor_px"] = getattr(app, "_cursor", None)
        app.on_press(cx, cy, left)
        for k in range(1, 4):
            app.on_drag(cx + 8 * k, cy, 8, 0)
        app.on_release(cx + 24, cy, left)
        viewer.paint_mode = False
        out["painted_by_mouse"] = "colour" in doc.paint and doc.can_undo
        yield
        viewer.act(doc.set_gaussian, 0, colour=[0.55, 0.45, 0.12], mass=0.005)
        viewer.act(doc.add_gaussian, 0, offset=[0.0, 0.0, 0.02], scales=[0.004, 0.015, 0.0])
        viewer.act(doc.set_shell, seed=4, impulses_per_cell=6.0)
        viewer.act(doc.set_field, "bend", 15.0)
        viewer.act(doc.set_wind, strength=0.3)
        out["refused"] = not viewer.act(doc.set_shell, cell_size=0.001)   # kernel overflows
        viewer.view.orbit(0.15, 0.05)
        viewer.act(viewer.view_to_scene)
        yield
        # paint density down along a row of frame pixels (the same calls as a mouse drag)
        viewer.brush.field, viewer.brush.radius = "density", 0.25
        viewer.brush.strength, viewer.brush.value = 1.0, (0.0,)
        w, h = viewer.frame.shape[1], viewer.frame.shape[0]
        out["hit"] = viewer.paint_at(0.3 * w, 0.8 * h, new_stroke=True)
        for k in range(1, 6):
            viewer.paint_at((0.3 + 0.08 * k) * w, 0.8 * h)
        viewer.end_paint()
        yield
        viewer.brush.field = "orientation"
        viewer.paint_at(0.2 * w, 0.6 * h, new_stroke=True)
        viewer.paint_at(0.5 * w, 0.6 * h)
        viewer.end_paint()
        # keys through the window's handler: Ctrl+Z, Ctrl+Y, F12
        k = viewer.wnd.keys
        ctrl = type("Mods", (), {"ctrl": True, "shift": False, "alt": False})()
        plain = type("Mods", (), {"ctrl": False, "shift": False, "alt": False})()
        before = doc.text(), dict(doc.paint)
        app.on_key(k.Z, k.ACTION_PRESS, ctrl)
        out["undone"] = "orientation" not in doc.paint
        app.on_key(k.Y, k.ACTION_PRESS, ctrl)
        out["redone"] = doc.text() == before[0] and "orientation" in doc.paint
        n_shots = viewer.n_shots
        app.on_key(k.F12, k.ACTION_PRESS, plain)
        out["f12"] = viewer.n_shots == n_shots + 1
        yield
        # unsaved changes guard quitting: the window's close button, then Escape's action
        viewer.wnd._window.dispatch_event("on_close")     # pyglet may queue it: one frame
        yield
        out["close_button_prompt"] = viewer.prompt
        out["closing_after_button"] = viewer.wnd.is_closing or viewer.closed
        viewer.answer("cancel")
        yield
        out["quit_dirty"] = viewer.request_quit()
        out["prompt"] = viewer.prompt
        yield
        viewer.answer("cancel")
        out["closed_after_cancel"] = viewer.closed
        out["saved"] = viewer.save()
        out["reloaded"] = viewer.reload()
        viewer.reset_view()
        yield
        yield
        out["shots"] = viewer.screenshot("scripted")
        out["layout"] = viewer.layout()
        out["method"], out["knobs"] = viewer.method, viewer.knobs_for()
        out["stats"] = viewer.frame_stats()
        out["dirty"] = viewer.doc.dirty
        # the reference of this view in the background: frames go on while it renders
        viewer.expand_all = True
        viewer.start_reference(spp=4)
        import os, signal
        os.kill(viewer.ref.proc.pid, signal.SIGSTOP)   # the reference cannot progress...
        running = []
        for _ in range(3):                             # ...and the window's frames go on
            yield
            running.append(viewer.ref.running)
        out["frames_while_reference_stopped"] = running
        os.kill(viewer.ref.proc.pid, signal.SIGCONT)
        while viewer.ref.running:
            yield
        out["reference_state"] = viewer.ref.state
        yield
        yield
        out["final_layout"] = [p[0] for p in viewer.layout()]
        out["flip"] = None if viewer.ref_cmp is None else viewer.ref_cmp["flip"]
        out["final"] = viewer.screenshot("final")
        json.dump(out, open(OUT, "w"), default=str)
        viewer.request_quit()
        yield
''')


def have_xvfb():
    return shutil.which("xvfb-run") is not None


@pytest.mark.skipif(not have_xvfb(), reason="needs xvfb-run (Debian package xvfb)")
def test_scripted_window_run(tmp_path):
    pytest.importorskip("moderngl_window")
    pytest.importorskip("imgui_bundle")
    scene = tmp_path / "grass.toml"
    text = open(os.path.join(SCENES, "grass.toml")).read().replace(
        "resolution = [256, 256]", "resolution = [96, 80]")
    scene.write_text(text)
    out = tmp_path / "out.json"
    script = tmp_path / "script.py"
    script.write_text(f"OUT = {str(out)!r}\n" + SCRIPT)
    cmd = ["xvfb-run", "-a", "-s", "-screen 0 1280x800x24", sys.executable, "-m",
           "mi_shellnoise", "view", str(scene), "--script", str(script), "--size", "760",
           "420", "--screenshots", str(tmp_path / "shots")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=400, cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["first_frame"] and res["refused"] and res["hit"]
    assert res["orbited"] and res["painted_by_mouse"] and res["cursor_px"] > 1
    assert res["undone"] and res["redone"] and res["f12"]
    assert res["drag_frame"] == [40, 48] and res["after_drag_frame"] == [80, 96]
    assert res["close_button_prompt"] == "quit" and res["closing_after_button"] is False
    assert res["quit_dirty"] is False and res["prompt"] == "quit"
    assert res["closed_after_cancel"] is False and res["reloaded"] is True
    assert res["dirty"] is False
    # the Mitsuba reference ran beside the window without blocking it, and is shown with
    # its error map and FLIP
    assert res["reference_state"] == "done"
    assert res["frames_while_reference_stopped"] == [True, True, True]
    assert res["final_layout"] == ["frame", "reference", "error"]
    assert 0 < res["flip"] < 1
    # the saved file: comments kept, every edit there, painted fields beside it
    saved = scene.read_text()
    assert "# the blade reaches 0.1 from its root" in saved
    sc = scene_mod.load(str(scene))
    assert len(sc.kernel()) == 2 and sc.shell["seed"] == 4 and sc.fields["bend"] == 15.0
    assert sc.fields["density"]["type"] == "vertex" and sc.fields["orientation"]["type"] == "vertex"
    assert sc.fields["colour"]["type"] == "vertex"
    for f in ("density", "orientation", "colour"):
        assert os.path.exists(os.path.join(sc.base_dir, sc.fields[f]["file"]))
    assert sc.camera.origin != scene_mod.loads(text).camera.origin      # the view was saved
    # the screenshot against a headless (EGL) render of the saved scene
    shot, _ = imageio.read_exr(res["shots"]["exr"])
    from realtime import Renderer, context
    try:
        ctx = context.create()
    except Exception as e:     # noqa: BLE001
        pytest.skip(f"no headless OpenGL 4.3: {e}")
    rr = Renderer(sc.noise(), sc.camera, sc.background, ctx=ctx)
    head = rr.render(res["method"], **res["knobs"])
    assert shot.shape == head.shape == (80, 96, 4)
    assert np.all(np.isfinite(shot))
    assert np.abs(shot - head).max() < 1e-4, np.abs(shot - head).max()
    d = scene_mod.loads(text).noise().fields["density"]
    assert np.min(sc.noise().fields["density"]) < 0.5 * np.min(d)      # the paint is there
    # the window showed exactly the frame's pixels (integer zoom, nearest)
    win = np.asarray(__import__("PIL.Image").Image.open(res["shots"]["window"]))[..., :3]
    name, x, y, w, h = res["layout"][0]
    assert name == "frame" and w % 96 == 0 and h % 80 == 0
    crop = win[y:y + h, x:x + w]
    s = w // 96
    expect = np.repeat(np.repeat(imageio.to_srgb8(shot[..., :3]), s, 0), s, 1)
    assert np.abs(crop.astype(int) - expect).max() <= 1


CRASH = textwrap.dedent('''
    import os
    def run(viewer):
        yield
        viewer.act(viewer.doc.set_shell, seed=21)
        viewer.act(viewer.doc.set_gaussian, 0, mass=0.0045)
        assert viewer.autosave(force=True)
        yield
        os._exit(7)                       # the session dies with unsaved edits
''')

RECOVER = textwrap.dedent('''
    import json
    def run(viewer):
        yield
        out = {"prompt": viewer.prompt}
        viewer.answer("recover")
        out["dirty"] = viewer.doc.dirty
        out["seed"] = viewer.doc.scene.shell["seed"]
        yield
        viewer.save()
        viewer.request_quit()
        out["closed"] = viewer.closed
        json.dump(out, open(OUT, "w"))
        yield
''')


@pytest.mark.skipif(not have_xvfb(), reason="needs xvfb-run (Debian package xvfb)")
def test_edits_survive_a_crash(tmp_path):
    pytest.importorskip("moderngl_window")
    pytest.importorskip("imgui_bundle")
    scene = tmp_path / "grass.toml"
    text = open(os.path.join(SCENES, "grass.toml")).read().replace(
        "resolution = [256, 256]", "resolution = [48, 40]")
    scene.write_text(text)
    out = tmp_path / "out.json"

    def view(script_text):
        script = tmp_path / "s.py"
        script.write_text(f"OUT = {str(out)!r}\n" + script_text)
        return subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1024x768x24", sys.executable,
                               "-m", "mi_shellnoise", "view", str(scene), "--script",
                               str(script), "--size", "700", "400"],
                              capture_output=True, text=True, timeout=300, cwd=tmp_path)
    r = view(CRASH)
    assert r.returncode == 7, r.stderr[-3000:]
    assert scene.read_text() == text                         # the file was never touched
    r = view(RECOVER)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res == {"prompt": "recover", "dirty": True, "seed": 21, "closed": True}
    sc = scene_mod.load(str(scene))
    assert sc.shell["seed"] == 21 and sc.shell["kernel"][0]["mass"] == 0.0045
    assert not any(p.name.endswith(".recovery") for p in tmp_path.iterdir())
