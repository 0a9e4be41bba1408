"""Painting per-vertex fields: file vertex order, brushes, strokes saved and read back."""
import os
import textwrap

import numpy as np
import pytest

import mi_shellnoise.mitsuba  # noqa: F401  (points Dr.Jit at a usable libLLVM first)
from mi_shellnoise import scene as scene_mod
from mi_shellnoise.model import meshes
from mi_shellnoise.viewer.edits import Document
from mi_shellnoise.viewer.paint import Brush, Surface, dab, falloff, stroke_line


@pytest.fixture
def soup(tmp_path):
    """A 2 x 2 plane (y up) written as a triangle soup: every face has its own 3 vertices, so
    the file's vertex order differs from the merged mesh's (the case vertex_map is for)."""
    m = meshes.plane((2.0, 2.0), 8)
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    rng = np.random.default_rng(0)
    F = F[rng.permutation(len(F))]
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in V[F.reshape(-1)]]
    lines += [f"f {3 * i + 1} {3 * i + 2} {3 * i + 3}" for i in range(len(F))]
    (tmp_path / "soup.obj").write_text("\n".join(lines) + "\n")
    p = tmp_path / "soup.toml"
    p.write_text(textwrap.dedent("""
        # a painted plane
        [mesh]
        file = "soup.obj"
        [shell]
        cell_size = 0.05
        impulses_per_cell = 4.0
        seed = 3
        [[shell.kernel]]
        offset = [0.0, 0.0, 0.01]
        scales = [0.003, 0.003, 0.008]
        mass = 1e-4
        [fields]
        density = 0.5      # painted below
        [camera]
        origin = [0.0, 3.0, 0.01]
        target = [0.0, 0.0, 0.0]
    """))
    return str(p)


def surface_of(doc):
    return Surface(doc.scene.load_mesh())


def test_surface_is_in_file_order(soup):
    doc = Document(soup)
    s = surface_of(doc)
    assert s.n_file_vertices == 3 * 128 and len(s.mesh.vertices) == 81
    file_v = np.array([list(map(float, l.split()[1:])) for l in
                       open(os.path.join(doc.base_dir, "soup.obj")) if l.startswith("v ")])
    assert np.allclose(s.P, file_v)
    assert np.allclose(s.N, [0, 1, 0])


def test_falloff():
    d = np.linspace(0, 2, 9)
    f = falloff(d, 1.0)
    assert f[0] == 1 and np.all(f[d >= 1] == 0) and np.all(np.diff(f) <= 0)


def test_density_stroke_saved_and_read_back(soup):
    doc = Document(soup)
    s = surface_of(doc)
    init = lambda: s.initial("density", doc.scene.fields.get("density"), doc.base_dir)  # noqa
    arr = doc.begin_stroke("density", init)
    assert arr.shape == (s.n_file_vertices, 1) and np.all(arr == 0.5)
    hit = s.pick([0.5, 2.0, 0.5], [0.0, -1.0, 0.0])
    assert np.allclose(hit, [0.5, 0.0, 0.5])
    n = stroke_line(arr, s, [hit, hit + [0.2, 0, 0]], Brush("density", 0.4, 1.0, (0.0,)))
    assert n > 0
    assert doc.stroke_field == "density"
    doc.end_stroke()
    a = doc.paint["density"][:, 0]
    near = np.linalg.norm(s.P - [0.6, 0, 0.5], axis=1) < 0.1
    far = np.linalg.norm(s.P - [0.6, 0, 0.5], axis=1) > 0.45
    assert np.all(a[near] < 0.2) and np.all(a[far] == 0.5)
    # duplicated file vertices (same position) got the same value
    key = np.round(s.P, 6)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    for g in range(inv.max() + 1):
        assert np.ptp(a[inv.reshape(-1) == g]) == 0
    live = scene_mod.from_dict(doc.raw(), doc.path).noise()
    doc.save()
    sc = scene_mod.load(soup)
    spec = sc.fields["density"]
    assert spec["type"] == "vertex" and spec["file"].startswith("soup.density.")
    saved = sc.noise()
    assert np.array_equal(saved.fields["density"], live.fields["density"])
    d = saved.fields["density"]
    P = saved.cells.P
    assert d[np.linalg.norm(P - [0.6, 0, 0.5], axis=1) < 0.05].max() < 0.2
    # untouched beyond the brush reach + one triangle (barycentric interpolation)
    assert np.allclose(d[np.linalg.norm(P - [0.6, 0, 0.5], axis=1) > 0.5 + 0.36], 0.5, atol=1e-12)
    assert "# a painted plane" in open(soup).read()


def test_comb_stroke_turns_the_tangent_frame(soup):
    doc = Document(soup)
    s = surface_of(doc)
    with doc.stroke("orientation", lambda: s.initial("orientation", None)) as arr:
        stroke_line(arr, s, [[-0.8, 0, 0.0], [0.8, 0, 0.0]], Brush("orientation", 0.3, 1.0))
    o = doc.paint["orientation"]
    on_path = (np.abs(s.P[:, 2]) < 0.05) & (np.abs(s.P[:, 0]) < 0.6)
    assert np.allclose(np.abs(o[on_path, 0]), 1, atol=1e-3)
    T = scene_mod.from_dict(doc.raw(), doc.path).noise().T
    n = scene_mod.from_dict(doc.raw(), doc.path).noise()
    sel = (np.abs(n.cells.P[:, 2]) < 0.04) & (np.abs(n.cells.P[:, 0]) < 0.5)
    assert sel.sum() > 5 and np.all(np.abs(T[sel, 0]) > 0.999)
    # undo removes the stroke
    doc.undo()
    assert "orientation" not in doc.paint


def test_scale_and_colour_brushes(soup):
    doc = Document(soup)
    s = surface_of(doc)
    with doc.stroke("colour", lambda: s.initial("colour", None)) as arr:
        dab(arr, s, [0.0, 0.0, 0.0], Brush("colour", 0.5, 1.0, (1.0, 0.0, 0.0)))
    with doc.stroke("scale", lambda: s.initial("scale", None)) as arr:
        dab(arr, s, [0.0, 0.0, 0.0], Brush("scale", 0.5, 1.0, (0.5, 0.5, 0.5)))
    c = doc.paint["colour"]
    centre = np.linalg.norm(s.P, axis=1) < 1e-9
    assert np.allclose(c[centre], [1, 0, 0]) and np.all(c[np.linalg.norm(s.P, axis=1) > 0.6] == 1)
    assert np.allclose(doc.paint["scale"][centre], 0.5)
    n = scene_mod.from_dict(doc.raw(), doc.path).noise()
    assert np.all(n.fields["scale"] > 0) and np.all(np.isfinite(n.gaussians().mean))
    doc.save()
    assert len(scene_mod.load(soup).noise().gaussians()) == len(n.gaussians())
    # painting over an expression starts from the expression's values
    doc.set_field("density", "0.5 + 0.4 * x")
    init = s.initial("density", doc.scene.fields["density"], doc.base_dir)
    assert np.allclose(init[:, 0], 0.5 + 0.4 * s.P[:, 0], atol=1e-6)


def test_non_finite_stroke_is_refused(soup):
    doc = Document(soup)
    s = surface_of(doc)
    arr = doc.begin_stroke("bend", lambda: s.initial("bend", None))
    arr[0] = np.nan
    with pytest.raises(Exception, match="finite"):
        doc.end_stroke()
    assert "bend" not in doc.paint and not doc.dirty


def test_close_removes_only_unused_session_files(soup):
    doc = Document(soup)
    s = surface_of(doc)
    for v in (0.1, 0.9):
        with doc.stroke("density", lambda: s.initial("density", 0.5)) as arr:
            dab(arr, s, [0, 0, 0], Brush("density", 0.5, 1.0, (v,)))
        doc.save()
    files = sorted(f for f in os.listdir(doc.base_dir) if f.endswith(".npy"))
    assert len(files) == 2
    doc.close()
    left = [f for f in os.listdir(doc.base_dir) if f.endswith(".npy")]
    assert left == [scene_mod.load(soup).fields["density"]["file"]]
