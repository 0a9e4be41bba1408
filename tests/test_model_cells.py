"""Shell cells cover the surface (bunny, open meshes, duplicated vertices) and are exact."""
import numpy as np
import pytest
import trimesh

from mi_shellnoise.model import cells as C
from mi_shellnoise.model import meshes


def covered(cells, pts):
    keys = set(map(tuple, cells.ijk.tolist()))
    ijk = np.floor(pts / cells.h).astype(np.int64)
    return np.array([tuple(k) in keys for k in ijk.tolist()])


@pytest.mark.parametrize("h", [0.15, 0.4])
def test_bunny_surface_covered_and_closest_points_exact(h):
    m = meshes.load_mesh("bunny")
    cl = C.shell_cells(m, h, (0.0, 0.05))
    pts, fi = trimesh.sample.sample_surface(m, 20000, seed=1)
    assert covered(cl, pts).all()
    assert not np.any(cl.cut)                          # closed: no boundary cut anywhere
    lifted = pts + 0.05 * m.face_normals[fi]          # the top of the shell too
    assert covered(cl, lifted).all()
    # a cell's first record (slot 0) is its closest point; further layers lie farther
    sel = np.random.default_rng(0).choice(np.nonzero(cl.slot == 0)[0], 300, replace=False)
    _, d, _ = trimesh.proximity.closest_point(m, cl.centres()[sel])
    assert np.allclose(d, cl.distance[sel], atol=1e-9)
    more = np.nonzero(cl.slot > 0)[0]
    assert np.all(cl.distance[more] >= cl.distance[more - 1])
    assert np.all(np.all(cl.ijk[more] == cl.ijk[more - 1], 1))
    assert np.allclose(np.linalg.norm(cl.N, axis=1), 1)
    reach = 0.05 + 0.5 * np.sqrt(3) * h                     # P is within reach of the centre
    assert np.all(np.linalg.norm(cl.P_local - 0.5 * h, axis=1) <= reach + 1e-12)


def test_open_mesh_and_duplicated_vertices():
    s = meshes.sphere(1.0, 3)
    keep = s.triangles_center[:, 1] > 0                # an open hemisphere
    soup = trimesh.Trimesh(s.triangles[keep].reshape(-1, 3),
                           np.arange(3 * keep.sum()).reshape(-1, 3), process=False)  # STL-like
    m = meshes.clean(soup, "soup")
    assert len(m.vertices) < len(soup.vertices)        # duplicates merged
    cl = C.shell_cells(m, 0.1)
    pts, _ = trimesh.sample.sample_surface(m, 20000, seed=2)
    assert covered(cl, pts).all()
    # smooth normals across the merged seams: the normal at P is close to the radial direction
    P = cl.P
    radial = P / np.linalg.norm(P, axis=1, keepdims=True)
    assert np.min(np.sum(cl.N * radial, 1)) > 0.97


def test_plane_cells_straddle_and_cut_at_the_boundary():
    cl = C.shell_cells(meshes.plane((1.0, 1.0)), 0.1)
    assert set(np.unique(cl.ijk[:, 1]).tolist()) == {-1, 0}
    assert np.allclose(cl.N, [0, 1, 0])
    cut = cl.cut[np.any(cl.cut[:, :3] != 0, axis=1)]
    assert len(cut) and np.allclose(np.linalg.norm(cut[:, :3], axis=1), 1)
    assert np.allclose(cut[:, 1], 0)                    # in the tangent plane
    # the cut line passes through the boundary: world x.e = 0.5 for the outward normal e
    idx = np.nonzero(np.any(cl.cut[:, :3] != 0, axis=1))[0]
    world = cl.cut[idx, 3] + np.sum(cl.ijk[idx] * cl.h * cl.cut[idx, :3], 1)
    assert np.allclose(world, 0.5)


def test_tangent_frame_projects_orientation():
    N = np.array([[0, 0, 1.0], [0, 0, 1.0], [0, 1.0, 0]])
    T = C.tangent_frame(N, np.array([[1.0, 0, 1], [0, 0, 1], [0, 1, 0]]))
    assert np.allclose(T[0], [1, 0, 0])
    assert np.allclose(np.sum(T * N, 1), 0) and np.allclose(np.linalg.norm(T, axis=1), 1)


def test_bad_meshes(tmp_path):
    with pytest.raises(meshes.MeshError, match="not found"):
        meshes.load_mesh(str(tmp_path / "nope.obj"))
    bad = tmp_path / "bad.obj"
    bad.write_text("this is not a mesh\n")
    with pytest.raises(meshes.MeshError, match="bad.obj"):
        meshes.load_mesh(str(bad))
    empty = tmp_path / "empty.obj"
    empty.write_text("v 0 0 0\nv 1 0 0\n")
    with pytest.raises(meshes.MeshError, match="empty.obj"):
        meshes.load_mesh(str(empty))


def test_records_do_not_depend_on_the_split_and_a_tall_shell_has_few_pairs(monkeypatch):
    """Pieces only enumerate (piece, cell) pairs: splitting at 4 reach (a tall shell) gives the
    records of splitting at 2 h, bit for bit, with far fewer pairs (a plane of unit side with
    heights to 0.15 at h = 0.01: 3.3 M pairs instead of 1.2 G, which the pair guard refused)."""
    m = meshes.sphere(1.0, 2)
    got = []
    for k in (C.SPLIT_REACH, 0.0):
        monkeypatch.setattr(C, "SPLIT_REACH", k)
        got.append(C.shell_cells(m, 0.1, (0.0, 0.3)))
    for f in ("ijk", "slot", "P_local", "N", "face", "bary", "distance", "cut"):
        assert np.array_equal(getattr(got[0], f), getattr(got[1], f)), f
    monkeypatch.undo()
    p = meshes.plane((1.0, 1.0))
    h, reach = 0.01, 0.15 + 0.5 * np.sqrt(3) * 0.01
    pv, _ = C._split(np.asarray(p.vertices), np.asarray(p.faces), C.split_length(h, reach))
    lo, hi = C._box(pv, h, reach)
    assert np.prod(hi - lo + 1, 1).sum() < 4e6
