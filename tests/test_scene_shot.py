"""The rest of a production shot in scene files: [body], [[object]], [environment], area and
spot lights; the plain-data API renderers consume; one-line errors for bad input."""
import numpy as np
import pytest

from mi_shellnoise import imageio, scene as S

BASE = """
[mesh]
shape = "sphere"
radius = 1.0
subdivisions = 2
[shell]
cell_size = 0.2
impulses_per_cell = 1.0
[[shell.kernel]]
offset = [0.0, 0.0, 0.05]
scales = [0.02, 0.02, 0.05]
mass = 0.001
colour = [0.6, 0.4, 0.2]
"""


def test_body_default_follows_closedness():
    sc = S.loads(BASE, "s.toml")
    b = sc.body                                     # a sphere is closed: drawn by default
    assert b is not None and b.bsdf.type == "diffuse"
    assert b.bsdf.reflectance == (0.6, 0.4, 0.2)    # the first kernel Gaussian's colour
    v, f, n = b.mesh()
    assert v.shape[1] == 3 and f.shape[1] == 3 and n.shape == v.shape
    r = np.linalg.norm(v, axis=1)
    assert np.allclose(r, 1.0, atol=1e-9)
    assert S.loads(BASE + "[body]\nvisible = false\n", "s.toml").body is None
    plane = BASE.replace('shape = "sphere"\nradius = 1.0\nsubdivisions = 2',
                         'shape = "plane"\nsize = [1.0, 1.0]')
    assert S.loads(plane, "p.toml").body is None                 # open: off by default
    soil = S.loads(plane + '[body]\nvisible = true\nbsdf = { reflectance = 0.2 }\n', "p.toml")
    assert soil.body.bsdf.reflectance == (0.2, 0.2, 0.2) and soil.surfaces() == [soil.body]


def test_objects_environment_lights_api():
    text = BASE + """
[[object]]
name = "floor"
shape = "plane"
size = 10
rotate = [0.0, 45.0, 0.0]
translate = [0.0, -1.0, 0.0]
bsdf = { type = "plastic", reflectance = [0.3, 0.3, 0.3], roughness = 0.2 }
[[object]]
shape = "cube"
size = [1.0, 2.0, 3.0]
translate = [5.0, 0.0, 0.0]
bsdf = { type = "conductor", reflectance = 0.9 }
[environment]
radiance = [0.2, 0.3, 0.4]
scale = 2.0
[[light]]
type = "spot"
position = [0.0, 4.0, 0.0]
target = [0.0, 0.0, 0.0]
intensity = 10.0
cutoff_angle = 30.0
[[light]]
type = "area"
shape = "plane"
size = [1.0, 1.0]
rotate = [180.0, 0.0, 0.0]
translate = [0.0, 3.0, 0.0]
radiance = [5.0, 4.0, 3.0]
"""
    sc = S.loads(text, "s.toml")
    floor, box = sc.objects
    assert floor.name == "floor" and box.name == "object1"
    assert np.allclose(floor.vertices[:, 1], -1.0) and floor.normals is None     # flat
    lo, hi = box.bounds()
    assert np.allclose(lo, [4.5, -1.0, -1.5]) and np.allclose(hi, [5.5, 1.0, 1.5])
    assert floor.bsdf.mitsuba_dict()["type"] == "roughplastic"
    assert box.bsdf.mitsuba_dict()["type"] == "conductor"
    assert sc.environment.radiance == (0.4, 0.6, 0.8)            # scale folded in
    assert np.allclose(sc.environment.eval([[0, 1, 0], [1, 0, 0]]), [[0.4, 0.6, 0.8]] * 2)
    spot, area = sc.lights
    assert np.allclose(spot.direction, [0, -1, 0]) and spot.beam_width == 22.5
    v, f, _ = area.surface.mesh()
    tri = v[f[0]]
    n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    assert n[1] < 0 and np.allclose(v[:, 1], 3.0)                # emits downwards
    assert sc.has_emitters and len(sc.surfaces()) == 3


def test_envmap_file_and_lookup(tmp_path):
    h, w = 8, 16
    img = np.zeros((h, w, 3), np.float32)
    img[:, :, 0] = np.arange(w)[None, :]          # u in red
    img[:, :, 1] = np.arange(h)[:, None]          # v in green
    imageio.write_exr(str(tmp_path / "sky.exr"), img)
    p = tmp_path / "s.toml"
    p.write_text(BASE + '[environment]\ntype = "envmap"\nfile = "sky.exr"\nscale = 2.0\n')
    env = S.load(str(p)).environment
    assert env.image().shape == (h, w, 3)
    # straight up: v = 0 (row 0); -z: u = 0.5 (atan2(0, 1) = 0 -> u 0... Mitsuba: atan2(x, -z))
    up, mz = env.eval([[0, 1, 0], [0, 0, -1]])
    assert up[1] == 0.0
    assert mz[1] == 2 * (h // 2) and mz[0] == 0.0
    px = env.eval([[1, 0, 0]])[0]                  # atan2(1, 0) = pi/2 -> u = 0.25
    assert px[0] == 2 * (w // 4)


@pytest.mark.parametrize("extra, match", [
    ('[[object]]\nshape = "cone"\n', r"object\[0\]\.shape: expected one of"),
    ('[[object]]\nshape = "plane"\nbsdf = { type = "velvet" }\n', r"object\[0\]\.bsdf\.type"),
    ('[[object]]\nshape = "plane"\nbsdf = { reflectance = [2, 0, 0] }\n',
     r"object\[0\]\.bsdf\.reflectance: expected numbers in \[0, 1\]"),
    ('[[object]]\nshape = "plane"\nbsdf = { type = "diffuse", roughness = 0.1 }\n',
     r"object\[0\]\.bsdf\.roughness: unknown key"),
    ('[[object]]\nfile = "a.obj"\nshape = "plane"\n', r"object\[0\]: give either file"),
    ('[[object]]\nshape = "plane"\nsise = 3\n', r"object\[0\]\.sise: unknown key \(did you mean 'size'"),
    ('[[object]]\nname = "a"\nshape = "plane"\n[[object]]\nname = "a"\nshape = "cube"\n',
     r"object: names must be unique"),
    ('[[object]]\nshape = "plane"\nsize = [0, 1]\n', r"object\[0\]\.size: expected positive"),
    ('[body]\nvisible = 1\n', r"body\.visible: expected true or false"),
    ('[body]\ncolour = 1\n', r"body\.colour: unknown key"),
    ('[environment]\nfile = "nope.exr"\n', r"environment\.file: nope\.exr: not found"),
    ('[environment]\ntype = "sky"\n', r"environment\.type: expected"),
    ('[environment]\nradiance = [-1, 0, 0]\n', r"environment\.radiance: expected numbers in \[0, 1e\+06\]"),
    ('[environment]\nradiance = 1\n[render]\nbackground = 0.1\n', r"render\.background: not with"),
    ('[[light]]\ntype = "point"\nradiance = 3\n', r"light\[0\]\.radiance: not a key of a point"),
    ('[[light]]\ntype = "laser"\n', r"light\[0\]\.type: expected one of"),
    ('[[light]]\ntype = "spot"\ncutoff_angle = 10\nbeam_width = 20\n', r"light\[0\]\.beam_width"),
    ('[[light]]\ntype = "spot"\nposition = [0, 0, 0]\ntarget = [0, 0, 0]\n',
     r"light\[0\]\.target: the spot must point"),
    ('[[light]]\ntype = "area"\nradiance = 1\n', r"light\[0\]: expected file"),
    ('[[light]]\ntype = "area"\nshape = "torus"\n', r"light\[0\]\.shape: expected one of"),
])
def test_bad_shot_tables(extra, match):
    with pytest.raises(S.SceneError, match=match) as e:
        S.loads(BASE + extra, "bad.toml")
    assert str(e.value).startswith("bad.toml: ") and "\n" not in str(e.value)


def test_body_needs_a_mesh_and_missing_object_file(tmp_path):
    text = '[[impulse]]\nposition = [0, 0, 0]\n[[shell.kernel]]\nscales = [1, 1, 1]\n[body]\n'
    with pytest.raises(S.SceneError, match=r"body: needs a \[mesh\]"):
        S.loads(text, "e.toml")
    p = tmp_path / "s.toml"
    p.write_text(BASE + '[[object]]\nfile = "prop.obj"\n')
    sc = S.load(str(p))                            # meshes load lazily...
    with pytest.raises(S.SceneError, match=r"s\.toml: object\[0\]\.file: .*prop\.obj"):
        sc.objects[0].mesh()                       # ...and name the file when they fail


def test_showcase_scene():
    sc = S.load(S.example_scene("fur_bunny_lit"))
    assert sc.body is not None and [o.name for o in sc.objects] == ["floor"]
    assert sc.environment.type == "constant" and sc.lights[0].type == "directional"
    lo, _ = sc.body.bounds()
    assert sc.objects[0].vertices[:, 1].max() <= lo[1]           # the floor is under the bunny
