"""Fields and profiles (docs/MODEL.md s7): grid, vertex, wind and expression fields; profiles."""
import numpy as np
import pytest

from mi_shellnoise.model import fields as F
from mi_shellnoise.model import profile as P


def test_grid_is_trilinear_node_centred_and_clamped():
    rng = np.random.default_rng(0)
    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 3.0, 2.5])
    n = (4, 5, 3)
    nodes = [np.linspace(lo[a], hi[a], n[a]) for a in range(3)]
    X, Y, Z = np.meshgrid(*nodes, indexing="ij")
    affine = lambda p: 0.3 + 2 * p[..., 0] - p[..., 1] + 4 * p[..., 2]
    grid = affine(np.stack([X, Y, Z], -1))
    f = F.Field("density", {"type": "grid", "values": grid.tolist(),
                            "bounds": [lo.tolist(), hi.tolist()]}, 1)
    p = rng.uniform(lo, hi, (500, 3))
    N = np.tile([0, 0, 1.0], (500, 1))
    assert np.allclose(f.eval(p, N)[:, 0], affine(p), atol=1e-12)   # affine: exact inside
    out = p + np.array([5.0, 0, 0])
    assert np.allclose(f.eval(out, N)[:, 0], affine(np.clip(out, lo, hi)), atol=1e-12)


def test_vertex_field_is_barycentric_and_merges_duplicates():
    from mi_shellnoise.model import cells, meshes
    m = meshes.plane((2.0, 2.0), 4)
    vals = 1.0 + m.vertices[:, 0] - 0.5 * m.vertices[:, 2]          # linear on the plane
    f = F.Field("bend", {"type": "vertex", "values": vals.tolist()}, 1, n_vertices=len(vals))
    cl = cells.shell_cells(m, 0.25)
    got = f.eval(cl.P, cl.N, cl.face, cl.bary, np.asarray(m.faces))[:, 0]
    assert np.allclose(got, 1.0 + cl.P[:, 0] - 0.5 * cl.P[:, 2], atol=1e-12)
    # two file vertices merged into one: the field takes their mean
    g = F.Field("bend", {"type": "vertex", "values": [1.0, 3.0, 5.0]}, 1, n_vertices=3,
                vertex_map=np.array([0, 0, 1]))
    assert np.allclose(g.vertex[:, 0], [2.0, 5.0])
    with pytest.raises(F.FieldError, match=r"fields\.bend: expected one value per mesh vertex"):
        F.Field("bend", {"type": "vertex", "values": [1.0, 2.0]}, 1, n_vertices=3)


def test_wind_sways_about_its_direction_and_travels():
    rng = np.random.default_rng(1)
    p = rng.uniform(-3, 3, (400, 3))
    d = np.array([1.0, 0.0, 0.5])
    calm = F.wind(p, 0.0, d, strength=0.0)
    assert np.allclose(calm, d)
    w0 = F.wind(p, 0.0, d, strength=0.6, frequency=0.8, speed=0.5, gust=0.3)
    assert np.all(np.linalg.norm(w0 - d, axis=1) <= 0.6 * (1 + 0.3) + 1e-12)
    assert np.linalg.norm(w0 - d, axis=1).max() > 0.3         # it does sway
    # a travelling wave: moving by speed dt / frequency along the direction and by dt in time is the
    # same main wave (the gust term travels across, so compare with gust 0)
    dh = d / np.linalg.norm(d)
    a = F.wind(p, 0.0, d, strength=0.6, frequency=0.8, speed=0.5, gust=0.0)
    b = F.wind(p + 0.5 * 0.7 / 0.8 * dh, 0.7, d, strength=0.6, frequency=0.8, speed=0.5, gust=0.0)
    assert np.allclose(a, b, atol=1e-12)


def test_vector_expression_and_non_finite_result():
    f = F.Field("colour", ["x", "0.5", "abs(ny)"], 3)
    p = np.array([[0.25, 1.0, 2.0]])
    assert np.allclose(f.eval(p, np.array([[0.0, -1.0, 0.0]])), [[0.25, 0.5, 1.0]])
    with pytest.raises(F.FieldError, match=r"fields\.spin: not finite at x = \[0\.0"):
        F.Field("spin", "1 / x", 1).eval(np.zeros((1, 3)), np.array([[0, 0, 1.0]]))


def test_profiles_cover_their_stated_fractions():
    spot = P.make({"type": "spot", "radius": 0.25, "softness": 0.0})
    assert spot.shape == (P.RESOLUTION, P.RESOLUTION)
    assert spot.mean() == pytest.approx(np.pi * 0.25 ** 2, rel=0.03)
    assert spot[P.RESOLUTION // 2, P.RESOLUTION // 2] == 1 and spot[0, 0] == 0
    assert P.make({"type": "stripes", "width": 0.3}).mean() == pytest.approx(0.3, abs=1 / 64)
    assert P.make({"type": "checker", "cells": 4}).mean() == pytest.approx(0.5)
    assert P.make("uniform").shape == (1, 1)
    with pytest.raises(P.ProfileError, match=r"shell\.profile: unknown key\(s\) \['size'\]"):
        P.make({"type": "spot", "size": 1})
