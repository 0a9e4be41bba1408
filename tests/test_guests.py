"""Placed noises (``[[noise]]``, ``mi_shellnoise/guests.py``): hostile tables refused key by
key, renderers that draw one noise refuse a scene with guests, and a guest rendered by the
path tracer looks as its own scene does at any scale (its density divided by the scale)."""
from __future__ import annotations

import numpy as np
import pytest

from mi_shellnoise import scene as scene_mod
from mi_shellnoise.checks import SceneError

GUEST = """
[mesh]
shape = "sphere"
radius = 1.0
subdivisions = 2
[shell]
cell_size = 0.14
impulses_per_cell = 3.0
seed = 3
height = [0.0, 0.01]
[[shell.kernel]]
offset = [0.0, 0.0, 0.03]
scales = [0.012, 0.012, 0.03]
mass = 6.0e-4
colour = [0.9, 0.5, 0.3]
[body]
bsdf = { type = "diffuse", reflectance = [0.3, 0.2, 0.1] }
[environment]
type = "constant"
radiance = [0.5, 0.6, 0.8]
[material]
albedo = [0.8, 0.8, 0.8]
[camera]
origin = [0.0, 0.6, 3.4]
target = [0.0, 0.0, 0.0]
fov_y = 40.0
resolution = [20, 20]
[render]
max_depth = 3
"""

HOST = """
[mesh]                   # a small patch of its own, far out of view
shape = "plane"
size = [0.5, 0.5]
divisions = 1
translate = [0.0, -60.0, 0.0]
[shell]
cell_size = 0.1
impulses_per_cell = 1.0
[[shell.kernel]]
scales = [0.01, 0.01, 0.01]
mass = 1.0e-4
[environment]
type = "constant"
radiance = [0.5, 0.6, 0.8]
[material]
albedo = [0.8, 0.8, 0.8]
[render]
max_depth = 3
"""


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("table, message", [
    ('scene = 3', "noise[0].scene: expected a packaged scene's name"),
    ('scene = "nowhere.toml"', "noise[0].scene"),
    ('scene = "guest.toml"\nscale = 0', "noise[0].scale"),
    ('scene = "guest.toml"\nscale = -2', "noise[0].scale"),
    ('scene = "guest.toml"\nrotate = [1, 2]', "noise[0].rotate"),
    ('scene = "guest.toml"\ntranslate = [0, "x", 0]', "noise[0].translate"),
    ('scene = "guest.toml"\ntranslate = [0, 1e300, 0]', "noise[0].translate"),
    ('scene = "guest.toml"\ncolour = 1', "noise[0]"),
    ('scene = "../../../etc/passwd"', "noise[0].scene"),
])
def test_hostile_noise_tables_refused(tmp_path, table, message):
    write(tmp_path, "guest.toml", GUEST)
    host = write(tmp_path, "host.toml", HOST + "\n[[noise]]\n" + table + "\n")
    with pytest.raises(SceneError) as e:
        scene_mod.load(host)
    assert message in str(e.value) and "host.toml" in str(e.value)


def test_guests_cannot_nest_or_loop(tmp_path):
    write(tmp_path, "guest.toml", GUEST)
    write(tmp_path, "middle.toml", HOST + '\n[[noise]]\nscene = "guest.toml"\n')
    host = write(tmp_path, "host.toml", HOST + '\n[[noise]]\nscene = "middle.toml"\n')
    with pytest.raises(SceneError, match="cannot be nested"):
        scene_mod.load(host)
    selfish = write(tmp_path, "self.toml", HOST + '\n[[noise]]\nscene = "self.toml"\n')
    with pytest.raises(SceneError, match="cannot be nested"):
        scene_mod.load(selfish)


def test_guest_without_mesh_refused(tmp_path):
    write(tmp_path, "dots.toml", "[[impulse]]\nposition = [0, 0, 0]\n")
    host = write(tmp_path, "host.toml", HOST + '\n[[noise]]\nscene = "dots.toml"\n')
    with pytest.raises(SceneError, match=r"noise\[0\].scene: .*no \[mesh\]"):
        scene_mod.load(host)


def test_one_noise_renderers_refuse(tmp_path):
    from mi_shellnoise import guests
    from mi_shellnoise.mitsuba.reference import MethodError
    from mi_shellnoise.mitsuba.reference import choose_method
    write(tmp_path, "guest.toml", GUEST)
    sc = scene_mod.load(write(tmp_path, "host.toml", HOST + '\n[[noise]]\nscene = "guest.toml"\n'))
    assert choose_method(sc, "auto") == "path"
    for m in ("ea", "lit", "volprim", "medium"):
        with pytest.raises(MethodError, match="placed noise"):
            choose_method(sc, m)
    with pytest.raises(MethodError, match="placed noise"):
        choose_method(sc, "auto", noise_only=True)
    with pytest.raises(SceneError, match="realtime renderer renders one noise only"):
        guests.refuse(sc, "the realtime renderer")
    packaged = scene_mod.load(write(tmp_path, "pk.toml",
                                    HOST + '\n[[noise]]\nscene = "fur_bunny_lit"\n'))
    assert packaged.guests[0].scene.name == "fur_bunny_lit"
    assert len(packaged.surfaces()) == 1 and packaged.surfaces()[0].name == "noise0_body"


def test_guest_looks_as_its_own_scene_at_any_scale(tmp_path):
    """The guest at scale 2.5, turned and moved, seen by its own camera mapped the same way,
    renders the guest's own image: same paths (their numbers depend on the pixel and
    sample only), every length and 1/extinction times 2.5."""
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    from mi_shellnoise.mitsuba.reference import Reference
    from mi_shellnoise.model.kernel import euler_xyz_deg
    write(tmp_path, "guest.toml", GUEST)
    s, rot, t = 2.5, [0.0, 40.0, 0.0], np.array([3.0, 1.0, -2.0])
    host = scene_mod.load(write(tmp_path, "host.toml", HOST + (
        f'\n[[noise]]\nscene = "guest.toml"\nscale = {s}\nrotate = {rot}\n'
        f'translate = {t.tolist()}\n')))
    own = scene_mod.load(str(tmp_path / "guest.toml"))
    R = euler_xyz_deg(np.array(rot))
    cam = own.camera
    placed = lambda p: s * (R @ np.asarray(p, float)) + t   # noqa: E731
    host = host.with_camera(origin=tuple(placed(cam.origin)), target=tuple(placed(cam.target)),
                            up=tuple(R @ np.asarray(cam.up, float)), fov_y_deg=cam.fov_y_deg,
                            resolution=cam.resolution)
    a = Reference(own).render(16, 7)
    b = Reference(host).render(16, 7)
    assert np.all(np.isfinite(b))
    assert abs(b.mean() / a.mean() - 1) < 0.02
    assert np.sqrt(np.mean((a - b) ** 2)) < 0.05 * np.sqrt(np.mean(a ** 2))
    empty = Reference(scene_mod.load(write(tmp_path, "bare.toml", HOST)).with_camera(
        origin=host.camera.origin, target=host.camera.target, up=host.camera.up,
        fov_y_deg=cam.fov_y_deg, resolution=cam.resolution)).render(4, 7)
    assert abs(empty.mean() - b.mean()) > 0.1 * b.mean()      # the guest is there
