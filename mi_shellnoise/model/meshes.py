"""Surface meshes of a shell: files trimesh reads, procedural plane/terrain/sphere/torus, the bunny asset.

A mesh is cleaned once on load (duplicated vertices merged so that normals are smooth across
seams, degenerate triangles dropped, a triangle given twice in either winding kept once); an empty or unreadable mesh raises ``MeshError`` naming
the file. Normals are trimesh's vertex normals (angle-weighted means of the face normals) of
the merged mesh.
"""
from __future__ import annotations

import os
from importlib import resources

import numpy as np
import trimesh

ASSET_DIR = str(resources.files("mi_shellnoise") / "assets")
BUNNY = os.path.join(ASSET_DIR, "bunny_low.obj")
BUNNY_CREDIT = "Stanford bunny: Stanford Computer Graphics Laboratory (public domain)"


class MeshError(ValueError):
    pass


TEXT_FORMATS = {"obj", "off", "stl", "ply"}     # may be text: decoded here, not by trimesh


def load_mesh(path: str, limits=None) -> trimesh.Trimesh:
    """Read any mesh trimesh reads (scenes are concatenated) and clean it.

    The file is read as bytes (a regular file only, never a FIFO) and handed to trimesh as a
    stream: a text format in another encoding than UTF-8 (a latin-1 comment) is decoded here
    (UTF-8, else latin-1: the numbers are ASCII either way), and files the mesh names
    (an OBJ's ``mtllib``, textures) are not opened: only the geometry is read. What reading
    it will cost is estimated from its size (and lines) first and refused over the memory
    budget of ``limits`` (``resources.Limits.check_mesh_file``; None: no check)."""
    import io

    from .. import files
    if path in ("bunny", "@bunny"):
        path = BUNNY
    if not os.path.exists(path):
        raise MeshError(f"{path}: mesh file not found")
    ext = os.path.splitext(path)[1].lower().lstrip(".")
    if not ext:
        raise MeshError(f"{path}: no file extension: expected .obj, .ply, .stl, .off, .glb...")
    try:
        with files.open_input(path, "mesh") as f:
            head = f.read(1024)
            size = os.fstat(f.fileno()).st_size
        text = ext in TEXT_FORMATS and not _binary(ext, head)
        if limits is not None:
            limits.check_mesh_file(path, size, text, path)
        data = files.read_bytes(path, "mesh")
    except files.FileError as e:
        raise MeshError(str(e).split(": ", 1)[1]) from None
    except ValueError as e:          # the memory budget's ResourceError
        raise MeshError(str(e)) from None
    if text and not _utf8(data):
        data = data.decode("latin-1").encode("utf-8")
    try:
        m = trimesh.load(io.BytesIO(data), file_type=ext, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types on bad files
        raise MeshError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from e
    if not isinstance(m, trimesh.Trimesh):
        raise MeshError(f"{path}: no triangles in file")
    return clean(m, path)


def _utf8(data: bytes) -> bool:
    """Valid UTF-8, checked in chunks (no decoded copy of the whole file)."""
    import codecs
    dec = codecs.getincrementaldecoder("utf-8")()
    try:
        for i in range(0, len(data), 1 << 24):
            dec.decode(data[i:i + (1 << 24)])
        dec.decode(b"", final=True)
    except UnicodeDecodeError:
        return False
    return True


def _binary(ext: str, data: bytes) -> bool:
    """A binary STL or PLY (whose payload must not be re-encoded)."""
    if ext == "ply":
        head = data[:512]
        return b"format ascii" not in head
    if ext == "stl":
        return not data[:5].lower() == b"solid" or b"\0" in data[:1024]
    return False


def clean(m: trimesh.Trimesh, name: str = "mesh") -> trimesh.Trimesh:
    if len(m.faces) == 0 or len(m.vertices) == 0:
        raise MeshError(f"{name}: mesh is empty (no triangles)")
    if not np.all(np.isfinite(m.vertices)):
        raise MeshError(f"{name}: mesh has non-finite vertex coordinates")
    V = np.asarray(m.vertices, np.float64)
    uniq, vertex_map = np.unique(V, axis=0, return_inverse=True)   # exact duplicates merged
    vertex_map = vertex_map.reshape(-1)
    faces = vertex_map[np.asarray(m.faces, np.int64)]
    e1, e2 = uniq[faces[:, 1]] - uniq[faces[:, 0]], uniq[faces[:, 2]] - uniq[faces[:, 0]]
    area2 = np.linalg.norm(np.cross(e1, e2), axis=1)
    scale = max(np.ptp(uniq, axis=0).max(), 1e-300)
    n_faces = len(faces)
    faces = faces[area2 > 1e-14 * scale ** 2]
    if len(faces) == 0:
        raise MeshError(f"{name}: mesh has only degenerate triangles")
    # a triangle given twice (either winding) is one surface: kept once, the first (its other
    # copy would make the mesh look closed and cancel its vertex normals)
    _, first = np.unique(np.sort(faces, 1), axis=0, return_index=True)
    n_kept = len(faces)
    faces = faces[np.sort(first)]
    out = trimesh.Trimesh(uniq, faces, process=False)
    out.metadata["vertex_map"] = vertex_map        # file vertex -> merged vertex
    out.metadata["source_vertices"] = len(V)
    out.metadata["dropped_faces"] = n_faces - n_kept
    out.metadata["repeated_faces"] = n_kept - len(faces)
    return out


def topology(mesh) -> dict:
    """Counts of what the shell cares about: connected components (of triangles sharing a
    vertex), boundary edges (used by one triangle) and their loops, non-manifold edges (used
    by three or more), edges whose two triangles wind the opposite way (inconsistent normals)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    F = np.asarray(mesh.faces, np.int64)
    nv = len(mesh.vertices)
    he = np.stack([F, np.roll(F, -1, axis=1)], -1).reshape(-1, 2)      # directed half-edges
    key = np.sort(he, 1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    # a manifold edge is consistent when its two half-edges run opposite ways
    fwd = np.bincount(inv, weights=(he[:, 0] < he[:, 1]).astype(float), minlength=len(cnt))
    inconsistent = int(np.sum((cnt == 2) & (fwd != 1)))

    def n_components(a, b, used):
        g = coo_matrix((np.ones(len(a)), (a, b)), shape=(nv, nv))
        n, lab = connected_components(g, directed=False)
        return len(np.unique(lab[used])) if len(used) else 0

    used = np.unique(F)
    comps = n_components(np.concatenate([F[:, 0], F[:, 1]]), np.concatenate([F[:, 1], F[:, 2]]),
                         used)
    bnd = np.unique(key, axis=0)[cnt == 1]
    loops = n_components(bnd[:, 0], bnd[:, 1], np.unique(bnd)) if len(bnd) else 0
    return {"components": comps, "boundary_edges": int(len(bnd)), "boundary_loops": loops,
            "non_manifold_edges": int(np.sum(cnt > 2)), "inconsistent_edges": inconsistent,
            "dropped_faces": int(mesh.metadata.get("dropped_faces", 0)),
            "repeated_faces": int(mesh.metadata.get("repeated_faces", 0))}


def report(mesh) -> list[str]:
    """One line per unusual property of the mesh and what it means for the shell."""
    t = topology(mesh)
    out = []
    if t["components"] > 1:
        out.append(f"{t['components']} connected components: each is its own surface; where "
                   "two come within the shell's reach of each other, a cell there holds a record "
                   "(tangent plane and impulses) for each, so both keep their density")
    if t["boundary_edges"]:
        out.append(f"{t['boundary_edges']} boundary edges in {t['boundary_loops']} loop(s) (an "
                   "open mesh): the shell stops at the boundary (cut at the nearest boundary "
                   "edge; at corners it may overhang by less than h) and the surface's other "
                   "side shows through the openings")
    if t["non_manifold_edges"]:
        out.append(f"{t['non_manifold_edges']} non-manifold edges (three or more triangles on "
                   "one edge): the surfaces meeting there share averaged vertex normals, so fur "
                   "near them may lean the wrong way")
    if t["inconsistent_edges"]:
        out.append(f"{t['inconsistent_edges']} edges join triangles of opposite winding: the "
                   "normal flips across them, so the shell grows inward on the flipped side "
                   "and vertex normals there partly cancel")
    if t["dropped_faces"]:
        out.append(f"{t['dropped_faces']} degenerate triangles (zero area) dropped")
    if t["repeated_faces"]:
        out.append(f"{t['repeated_faces']} triangles given twice (the same three vertices, "
                   "either winding) kept once, with the first one's winding: one surface, "
                   "the shell on the side its normal faces")
    return out


def plane(size=(2.0, 2.0), divisions: int = 1) -> trimesh.Trimesh:
    """A square in the xz plane (y up, normal +y), centred at the origin: an open mesh."""
    n = int(divisions) + 1
    x, z = np.meshgrid(np.linspace(-size[0] / 2, size[0] / 2, n),
                       np.linspace(-size[1] / 2, size[1] / 2, n))
    v = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    f = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])   # +y facing
    return clean(trimesh.Trimesh(v, f, process=False), "plane")


def terrain(size=(2.0, 2.0), divisions: int = 1, height="0") -> trimesh.Trimesh:
    """A plane of ``divisions`` x ``divisions`` quads in xz (``plane``) lifted to
    y = ``height``(x, z), a formula of the grammar of ``expr`` (x, z the vertex's position;
    y, the normals and t read as 0, 1 and 0): rolling ground, an open mesh."""
    from .expr import Expression
    m = plane(size, divisions)
    v = np.asarray(m.vertices, np.float64).copy()
    n = len(v)
    zero = np.zeros(n)
    y = np.asarray(Expression(str(height))(x=v[:, 0], y=zero, z=v[:, 2], nx=zero,
                                           ny=np.ones(n), nz=zero, t=zero), np.float64)
    y = np.broadcast_to(y, (n,))
    if not np.all(np.isfinite(y)):
        raise ValueError(f"height: {height!r} is not finite at x, z = "
                         f"{v[np.argmin(np.isfinite(y)), [0, 2]].tolist()}")
    v[:, 1] = y
    return clean(trimesh.Trimesh(v, np.asarray(m.faces), process=False), "terrain")


def sphere(radius: float = 1.0, subdivisions: int = 4) -> trimesh.Trimesh:
    return clean(trimesh.creation.icosphere(subdivisions=int(subdivisions), radius=radius),
                 "sphere")


def torus(major_radius: float = 1.0, minor_radius: float = 0.35, sections=(64, 32)) -> trimesh.Trimesh:
    return clean(trimesh.creation.torus(major_radius, minor_radius, major_sections=sections[0],
                                        minor_sections=sections[1]), "torus")


PROCEDURAL = {"plane": plane, "terrain": terrain, "sphere": sphere, "torus": torus}
