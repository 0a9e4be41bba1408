"""Mesh notes at load: components, open boundaries, non-manifold edges, inconsistent winding
and dropped triangles are counted and reported (one line each, not an error)."""
import numpy as np
import trimesh

from mi_shellnoise import scene as scene_mod
from mi_shellnoise.model import meshes


def test_clean_meshes_have_no_notes():
    for m in (meshes.load_mesh("bunny"), meshes.sphere(), meshes.torus()):
        assert meshes.report(m) == []
        assert meshes.topology(m)["components"] == 1


def test_counts():
    t = meshes.topology(meshes.plane(divisions=3))          # 3x3 quads: 12 boundary edges
    assert (t["components"], t["boundary_edges"], t["boundary_loops"]) == (1, 12, 1)
    two = trimesh.util.concatenate([meshes.sphere(subdivisions=1),
                                    meshes.sphere(subdivisions=1).apply_translation([3, 0, 0])])
    assert meshes.topology(meshes.clean(two))["components"] == 2
    # three triangles on one edge: one non-manifold edge, 7 boundary edges
    V = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1.0]])
    fan = meshes.clean(trimesh.Trimesh(V, [[0, 1, 2], [1, 0, 3], [0, 1, 4]], process=False))
    t = meshes.topology(fan)
    assert t["non_manifold_edges"] == 1 and t["boundary_edges"] == 6
    # one face of a sphere flipped: its 3 edges wind inconsistently
    s = meshes.sphere(subdivisions=1)
    F = np.asarray(s.faces).copy()
    F[0] = F[0, ::-1]
    t = meshes.topology(meshes.clean(trimesh.Trimesh(s.vertices, F, process=False)))
    assert t["inconsistent_edges"] == 3 and t["boundary_edges"] == 0
    # a degenerate triangle is dropped and counted
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], float)
    m = meshes.clean(trimesh.Trimesh(V, [[0, 1, 2], [0, 1, 3]], process=False))
    assert meshes.topology(m)["dropped_faces"] == 1


def test_scene_prints_one_line_per_problem(tmp_path, capsys):
    s = meshes.sphere(subdivisions=1)
    F = np.asarray(s.faces).copy()
    F[0] = F[0, ::-1]
    parts = trimesh.util.concatenate([trimesh.Trimesh(s.vertices, F[1:], process=False),
                                      meshes.sphere(subdivisions=1).apply_translation([3, 0, 0])])
    parts.export(tmp_path / "m.obj")
    (tmp_path / "s.toml").write_text(
        '[mesh]\nfile = "m.obj"\n[shell]\ncell_size = 0.2\n[[shell.kernel]]\n'
        'scales = [0.02, 0.02, 0.05]\nmass = 1e-3\n')
    sc = scene_mod.load(str(tmp_path / "s.toml"))
    sc.noise()
    sc.load_mesh()                       # reported once per scene
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2, err
    assert all(line.startswith(f"note: {sc.path}: mesh: ") for line in err)
    assert "2 connected components" in err[0] and "3 boundary edges in 1 loop" in err[1]
