"""The counted work of a realtime frame (Renderer.count_work), against hand counts on tiny
scenes: Gaussians that hold the camera cover the whole viewport (every pixel one fragment per
splat draw), a Gaussian behind the camera covers none, and the ray march's loop iterations
follow from its lattice (one cell: a list of L Gaussians costs L + 1 iterations per segment of
up to 8 samples)."""
import numpy as np
import pytest

pytest.importorskip("moderngl")

from mi_shellnoise.camera import Camera  # noqa: E402
from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402

W, H = 16, 12
CAM = Camera((0, 0, -3), (0, 0, 0), (0, 1, 0), 30.0, (W, H))


def _renderer(gs):
    from realtime import context
    from realtime.renderer import Renderer
    try:
        context.create()
    except Exception as e:                       # no OpenGL 4.3 here
        pytest.skip(f"no OpenGL context: {e}")
    return Renderer(gs, CAM)


def _set(means, scale, mass=0.05):
    n = len(means)
    return GaussianSet(np.asarray(means, float), np.tile(np.eye(3), (n, 1, 1)),
                       np.full((n, 3), scale), np.full(n, mass), np.tile([0.8, 0.4, 0.2], (n, 1)))


def test_splat_work_matches_hand_counts():
    K = 3                                        # each holds the camera: a full-viewport quad
    r = _renderer(_set([[0, 0, -3]] * K, 1.0))
    P = W * H
    want = {"instancing": dict(fragments=K * P, pixel_fragments=0, splats=K, sort_keys=0),
            "oit": dict(fragments=K * P, pixel_fragments=P, splats=K, sort_keys=0),
            "hybrid": dict(fragments=2 * K * P, pixel_fragments=P, splats=2 * K, sort_keys=0),
            "sorted": dict(fragments=K * P, pixel_fragments=0, splats=K, sort_keys=K)}
    for m, w in want.items():
        got = r.count_work(m, measured=False)
        assert {k: got[k] for k in w} == w, m
        assert got["footprints"] == K and got["readback_bytes"] == P * 16, m
        assert got["gaussian_evaluations"] == got["group"] * (
            got["fragments"] + 4 * got["splats"] + got["footprints"]), m
    # instancing's depth test keeps few of its fragments: the count is what was rasterized
    r.render("instancing", measured=False)
    assert r.last_stats["fragments"] < K * P
    # supersampled 2x2: four times the fragments, the composite at 2x2, the downsample at 1x1
    got = r.count_work("oit", measured=False, supersample=2)
    assert got["fragments"] == 4 * K * P and got["pixel_fragments"] == 4 * P + P
    # the footprint pre-pass is the box's: the depth footprint has none
    assert r.count_work("oit", measured=False, footprint="depth")["footprints"] == 0
    r.release()


def test_a_kernel_behind_the_camera_draws_no_fragment():
    r = _renderer(_set([[0, 0, -6]], 0.1))
    got = r.count_work("oit", measured=False)
    assert got["splats"] == 1 and got["fragments"] == 0 and got["pixel_fragments"] == W * H
    r.release()


def test_counting_leaves_the_next_frame_unchanged_and_repeats_exactly():
    r = _renderer(_set([[0, 0, 0], [0.2, 0.1, 0.3], [0, 0, -3]], [0.2, 0.2, 0.2]))
    for m in ("instancing", "oit", "hybrid", "sorted", "raymarch"):
        before = r.render(m, measured=False)
        a = r.count_work(m, measured=False)
        b = r.count_work(m, measured=False)
        assert a == b, m
        assert np.array_equal(before, r.render(m, measured=False)), m
    r.release()


def _march_hand_count(r, step: float, list_len: int) -> int:
    """Iterations of raymarch.comp on a one-cell grid: every ray that meets the cell walks
    segments from the bin holding the ray's entry, each of at most 8 bins up to the first bin
    centred past the exit (at least one), while a segment starts before the exit (so the bin
    straddling the grid's end gets one), each costing its list's Gaussians plus one
    compositing; a ray that misses costs none."""
    g = r.grid
    assert list(g.dims) == [1, 1, 1]
    ii, jj = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d = CAM.ray_directions(ii.ravel(), jj.ravel())
    o = np.asarray(CAM.origin, float) - r.anchor     # the grid is in the GPU's frame
    lo = np.asarray(g.lo, float)
    hi = lo + g.c
    with np.errstate(divide="ignore"):
        inv = np.where(np.abs(d) > 1e-30, 1.0 / d, 1e30)
    ta, tb = (lo - o) * inv, (hi - o) * inv
    t_in = np.maximum(np.minimum(ta, tb).max(1), 0.0)
    t_out = np.maximum(ta, tb).min(1)
    f = np.float32                       # the shader's float32 arithmetic at the bin edges
    t_in, t_out, step = f(t_in), f(t_out), f(step)
    k = np.maximum(np.floor(t_in / step), f(0))
    k1 = np.ceil(t_out / step - f(0.5))
    segments = np.zeros(len(k))
    while True:
        going = (t_in < t_out) & (k * step < t_out)
        if not going.any():
            break
        segments += going
        k = np.where(going, k + np.clip(k1 - k, 1, 8), k)
    return int(((list_len + 1) * segments).sum())


@pytest.mark.parametrize("n, step_rel", [(1, 0.25), (1, 0.05), (2, 0.25)])
def test_march_iterations_match_hand_counts(n, step_rel):
    r = _renderer(_set([[0, 0, 0]] * n, 0.1, mass=0.01))   # thin: no ray stops early
    got = r.count_work("raymarch", measured=False, step_rel=step_rel)
    step = r.last_stats["passes"]["raymarch"]["step"]
    assert got["march_iterations"] == _march_hand_count(r, step, n) > 0
    assert got["fragments"] == got["splats"] == 0
    # raymarch filters by the pixel footprint: one pre-pass evaluation per kernel
    assert got["footprints"] == n
    assert got["gaussian_evaluations"] == got["march_iterations"] + got["footprints"]
    r.release()
