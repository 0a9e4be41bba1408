"""Layered meshes (surfaces within h of each other) get their full density: every layer
within a cell's reach has its own record and impulses (cells.py, one record per layer).

Per-face density: impulses are assigned to the triangle under their surface position and
counted per unit area against the model's mean, impulses_per_cell / h^2 (Poisson)."""
import numpy as np
import trimesh

from mi_shellnoise.model import cells as C
from mi_shellnoise.model import impulses as imp_mod
from mi_shellnoise.model import meshes

H = 0.1
LAM = 4.0
EXPECT = LAM / H ** 2          # impulses per unit area of every layer


def impulses(mesh, h=H, height=(0.0, 0.0), lam=LAM, seed=1):
    cl = C.shell_cells(mesh, h, height)
    n = len(cl)
    fields = dict(density=np.ones(n), bend=np.zeros(n), spin=np.zeros(n),
                  scale=np.ones((n, 3)), tint=np.ones((n, 3)))
    p = imp_mod.ShellParams(cell_size=h, impulses_per_cell=lam, seed=seed, height=height)
    T = C.tangent_frame(cl.N)
    return cl, imp_mod.generate(cl.ijk, h, cl.P_local, cl.N, T, fields, p, cut=cl.cut,
                                slot=cl.slot)


def per_face_density(mesh, pts):
    """Impulses per unit area of each triangle (by the triangle nearest to each point)."""
    _, _, tri = trimesh.proximity.closest_point(mesh, pts)
    return np.bincount(tri, minlength=len(mesh.faces)) / mesh.area_faces


def two_planes(gap, size=2.0, div=4):
    a, b = meshes.plane((size, size), div), meshes.plane((size, size), div)
    b = trimesh.Trimesh(np.asarray(b.vertices) + [0, gap, 0], b.faces, process=False)
    return meshes.clean(trimesh.util.concatenate([a, b]), "two planes")


def test_two_parallel_planes_a_third_of_h_apart():
    m = two_planes(H / 3)
    cl, imp = impulses(m)
    assert cl.slot.max() == 1 and np.mean(cl.slot == 1) > 0.4     # most cells see both
    # interior (away from the boundary cut by more than h): the full density on each plane
    x, y, z = imp.position.T
    inner = (np.abs(x) < 1.0 - 2 * H) & (np.abs(z) < 1.0 - 2 * H)
    area = (2.0 - 4 * H) ** 2
    for y0 in (0.0, H / 3):
        n = np.sum(inner & (np.abs(y - y0) < 1e-9))
        assert abs(n - EXPECT * area) < 4 * np.sqrt(EXPECT * area), (y0, n, EXPECT * area)
    assert np.all((np.abs(y) < 1e-9) | (np.abs(y - H / 3) < 1e-9))   # on the planes
    # per face (2 x 32 triangles of 0.125): none below half the expected density
    dens = per_face_density(m, imp.position)
    c = m.triangles_center
    far = (np.abs(c[:, 0]) < 0.5) & (np.abs(c[:, 2]) < 0.5)          # off the boundary band
    assert far.sum() == 16
    assert np.all(dens[far] > 0.5 * EXPECT), dens[far] / EXPECT
    assert abs(dens[far].mean() / EXPECT - 1) < 4 / np.sqrt(EXPECT * m.area_faces[far].sum())


def test_one_plane_is_unchanged_by_the_rule():
    """A single layer: one record per cell, the density of the model (lam per h^2)."""
    m = meshes.plane((2.0, 2.0), 4)
    cl, imp = impulses(m)
    assert cl.slot.max() == 0
    x, _, z = imp.position.T
    inner = (np.abs(x) < 1.0 - 2 * H) & (np.abs(z) < 1.0 - 2 * H)
    area = (2.0 - 4 * H) ** 2
    assert abs(inner.sum() - EXPECT * area) < 4 * np.sqrt(EXPECT * area)


def test_thin_closed_box():
    """A closed slab 3 x 3 x h/3: top and bottom get the full density away from the rim.
    (Within about reach of the rim the two join into one layer and get about half: the
    stated limit of docs/MODEL.md s11.)"""
    t = H / 3
    box = trimesh.creation.box(extents=(3.0, t, 3.0))
    for _ in range(3):              # interior vertices, so that normals are flat away from the rim
        box = box.subdivide()
    m = meshes.clean(trimesh.Trimesh(box.vertices, box.faces, process=False), "slab")
    assert m.is_watertight
    cl, imp = impulses(m, seed=4)
    x, y, z = imp.position.T
    rim = np.maximum(np.abs(x), np.abs(z))
    inner = rim < 1.5 - 2 * H
    area = (3.0 - 4 * H) ** 2
    for side in (1, -1):
        n = np.sum(inner & (np.sign(y) == side))
        assert abs(n - EXPECT * area) < 4 * np.sqrt(EXPECT * area), (side, n, EXPECT * area)
    dens = per_face_density(m, imp.position)
    c = m.triangles_center
    top_bottom = np.abs(np.abs(c[:, 1]) - t / 2) < 1e-9
    far = top_bottom & (np.maximum(np.abs(c[:, 0]), np.abs(c[:, 2])) < 1.5 - 2 * H)
    # 2 x 128 triangles of 0.07 a side: 28 impulses each on average
    assert far.sum() > 100
    assert abs(dens[far].mean() / EXPECT - 1) < 4 / np.sqrt(EXPECT * m.area_faces[far].sum())
    assert np.mean(dens[far] < 0.5 * EXPECT) < 0.02             # Poisson(28) <= 14: 0.3 %
