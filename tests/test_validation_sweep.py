"""Knob grids, the kernel-count knob, timing by median."""
import numpy as np
import pytest

from mi_shellnoise.model.gaussian import GaussianSet
from validation import methods, sweep


def test_knob_points_product_and_union():
    assert sweep.knob_points(None) == [{}]
    pts = sweep.knob_points({"a": [1, 2], "b": [3, 4, 5]})
    assert len(pts) == 6 and pts[0] == {"a": 1, "b": 3} and pts[-1] == {"a": 2, "b": 5}
    pts = sweep.knob_points({"grids": [{"a": [1, 2]}, {"k": [0.5]}]})
    assert pts == [{"a": 1}, {"a": 2}, {"k": 0.5}]
    assert sweep.knob_points({"a": 7}) == [{"a": 7}]


def test_kernel_subset_keeps_whole_kernels_and_expected_mass():
    n = 20000
    gs = GaussianSet(np.zeros((n, 3)), np.tile(np.eye(3), (n, 1, 1)), np.ones((n, 3)),
                     np.ones(n), np.ones((n, 3)), impulse=np.repeat(np.arange(n // 2), 2))
    assert methods.kernel_subset(gs, 1.0) is gs
    for keep in (0.5, 0.25):
        s = methods.kernel_subset(gs, keep)
        assert len(s) / n == pytest.approx(keep, abs=0.02)
        assert s.mass.sum() / gs.mass.sum() == pytest.approx(1.0, abs=0.05)
        counts = np.bincount(s.impulse)
        assert set(counts[counts > 0]) == {2}                  # both Gaussians of a kernel
    a, b = methods.kernel_subset(gs, 0.5), methods.kernel_subset(gs, 0.5)
    assert np.array_equal(a.impulse, b.impulse)                # deterministic


def test_time_point_takes_the_median_after_warmup():
    class S:
        def __init__(self):
            self.times = iter([1000.0, 5.0, 1.0, 3.0])         # first: warm-up (compilation)

        def frame(self):
            return np.zeros((2, 2, 3), np.float32), next(self.times)
    img, t = sweep.time_point(S(), {}, warmup=1, repeats=3)
    assert t["ms"] == 3.0 and t["all"] == [5.0, 1.0, 3.0]
    assert t["stop"] == "fixed" and t["met"] is False          # 3 frames: no 95 % interval


def test_no_gl_context_is_reported_missing(monkeypatch):
    from realtime import context

    def refuse(*a, **k):
        raise RuntimeError("no EGL display")
    monkeypatch.setattr(context, "create", refuse)
    why = methods.RealtimeMethod("oit").missing()
    assert why and "no OpenGL 4.3 context" in why and "no EGL display" in why
    assert "has no 'nope'" in methods.RealtimeMethod("nope").missing()


def test_time_point_repeats_until_the_interval_is_tight():
    from validation import timing

    class S:
        def __init__(self, times):
            self.times = iter(times)

        def frame(self):
            return np.zeros((1, 1, 3), np.float32), next(self.times)
    # steady frames: stops at 6 (the first count with a 95 % interval) once it is within 5 %
    _, t = sweep.time_point(S([100.0] + [10.0] * 40), {}, 1, 3, 25, 0.05, 60)
    assert len(t["all"]) == 6 and t["ms"] == 10.0
    assert t["met"] and t["stop"] == "interval" and t["rel_half_width"] == 0
    # noisy frames: keeps going to the cap, and says the criterion was missed
    rng = np.random.default_rng(0)
    noisy = list(rng.uniform(5, 20, 40))
    _, t = sweep.time_point(S(noisy), {}, 0, 3, 25, 0.05, 60)
    assert len(t["all"]) == 25 and t["stop"] == "max_repeats" and not t["met"]
    assert t["rel_half_width"] > 0.05
    assert t == dict(timing.summary(t["all"], rel_ci=0.05, stop="max_repeats"), all=t["all"])
    assert t["ci"][0] <= t["ms"] <= t["ci"][1] and t["coverage"] >= 0.95


class _Counted:
    """A 'realtime' method whose frames are counted (which knobs, how many)."""

    family = "realtime"
    name = "fake"

    def __init__(self):
        self.frames = []

    def options(self):
        return {"weight", "supersample"}

    def default_knobs(self):
        return {"weight": 0}                     # the table's default, written its own way

    def session(self):
        outer = self

        class S:
            def frame(self, weight=0, supersample=1):
                outer.frames.append((weight, supersample))
                return np.zeros((8, 8, 3), np.float32), 10.0 * supersample

            def work(self, weight=0, supersample=1):
                return {"gaussian_evaluations": 100 * supersample ** 2}
        return S()


def test_a_setting_is_timed_once_per_run():
    """The pixel-integration table's one-sample row is the sweep's own point (its timing,
    its frames) when the sweep has that setting (compared with the defaults filled in, as
    tests/test_validation_figures.py checks for the real methods)."""
    m = _Counted()
    sess = m.session()
    s = {"warmup": 1, "repeats": 3, "max_repeats": 3, "pixel_integration_budget_s": 60}
    points = [sweep.timed_record(m, sess, {"weight": 0}, s),
              sweep.timed_record(m, sess, {"weight": 7}, s)]
    assert points[0]["work"] == {"gaussian_evaluations": 100}
    n_sweep = len(m.frames)
    assert n_sweep == 8                           # (1 warm-up + 3) per point
    pix = sweep.pixel_integration_frames(m, sess, 4, s, points)
    one, many = pix
    assert one["timed_as"] == "fake weight=0" and one["ms"] == points[0]["ms"]
    assert one["timing"] is points[0]["timing"]
    assert m.frames[n_sweep:] == [(0, 4)]         # only the 4x4 setting rendered, once
    assert many["once"] and "timing" not in many and many["ms"] == 40.0
    assert many["work"] == {"gaussian_evaluations": 1600}
    # a setting the sweep lacks is timed by the same rule (warm-up, then the frames)
    m.frames.clear()
    pix = sweep.pixel_integration_frames(m, sess, 4, s, points[1:])
    assert "timed_as" not in pix[0] and m.frames == [(0, 1)] * 4 + [(0, 4)]
    assert pix[0]["timing"]["n"] == 3
    # and the 4x4 frame is skipped, said so, where it would exceed the budget (16 x 10 ms)
    s["pixel_integration_budget_s"] = 0.1
    m.frames.clear()
    pix = sweep.pixel_integration_frames(m, sess, 4, s, points)
    assert pix[1]["skipped"].startswith("4x4: about") and pix[1]["ms"] is None
    sweep.score(pix, np.zeros((8, 8, 3), np.float32))
    (row,) = sweep.pixel_table(pix)
    assert row["ms"] == points[0]["ms"] and row["ms_ss"] is None and row["note"]
    # a default the sweep lacks is not even rendered once when its twin would be over budget
    pix = sweep.pixel_integration_frames(m, sess, 4, s, points[1:])
    assert m.frames == [] and pix[0]["skipped"] == pix[1]["skipped"]
    (row,) = sweep.pixel_table(pix)
    assert row["flip"] is None and row["note"].startswith("neither rendered: 4x4: about")
