"""`bench realtime` times frames after a warm-up, never the first frame (its shader
compilation and first-use costs), whatever --max-frame-s says."""
import pytest

from realtime import bench


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class FakeRenderer:
    """Frames whose cost is known: the first of each method 40 s (compilation), then 2 s
    (slow) or 5 ms; the clock is advanced by the frame, not measured."""

    def __init__(self, clock, slow=()):
        self.clock, self.slow, self.seen = clock, set(slow), []
        self.last_stats = {}

    def render(self, method, **knobs):
        first = method not in self.seen
        self.seen.append(method)
        self.clock.t += 40.0 if first else (2.0 if method in self.slow else 0.005)
        return f"image of {method}"

    def count_work(self, method, **knobs):
        return {"gaussian_evaluations": 7}


def test_first_frames_are_never_timed(monkeypatch):
    clock = Clock()
    monkeypatch.setattr(bench.time, "perf_counter", clock)
    r = FakeRenderer(clock, slow=["raymarch"])
    out = bench.run_methods(r, ["instancing", "oit", "raymarch"], repeat=3, warmup=1,
                            max_frame_s=1.0, work=True)
    for m in ("instancing", "oit"):
        assert out[m]["runs_ms"] == pytest.approx([5.0] * 3) and out[m]["median_ms"] == \
            pytest.approx(5.0)
        assert out[m]["warmup_ms"] == pytest.approx([40000.0])
        assert out[m]["work"] == {"gaussian_evaluations": 7}
    # every warm-up exceeded --max-frame-s (compilation) and did not count; the slow method's
    # first timed frame did: it is timed on that frame alone
    assert out["raymarch"]["runs_ms"] == pytest.approx([2000.0])
    assert r.seen.count("raymarch") == 2 and r.seen.count("oit") == 4
    # warmup 0 still warms up once
    clock2 = Clock()
    monkeypatch.setattr(bench.time, "perf_counter", clock2)
    out = bench.run_methods(FakeRenderer(clock2), ["oit"], repeat=2, warmup=0)
    assert out["oit"]["runs_ms"] == pytest.approx([5.0, 5.0]) and "work" not in out["oit"]
