"""Hard cases: every case builds, the closed form of one-colour sets agrees with the oracle, and
the verdicts fail what must fail (non-finite, out of bounds, raising, over tolerance)."""
import numpy as np
import pytest

from mi_shellnoise.camera import Camera
from mi_shellnoise.model import oracle
from mi_shellnoise.model.gaussian import GaussianSet
from validation import hardcases


def test_cases_build_finite_sets():
    names = set()
    for hc in hardcases.cases():
        if hc.name == "million_one_pixel":
            gs = hardcases._million_one_pixel(2000)
        else:
            gs = hc.build()
        names.add(hc.name)
        for k in ("mean", "frame", "scale", "mass", "colour"):
            assert np.all(np.isfinite(getattr(gs, k))), (hc.name, k)
    assert {"flat_edge_on", "grazing_view", "near_singular", "far_1e5", "million_one_pixel",
            "subpixel", "camera_inside", "empty"} <= names
    assert len(hardcases._empty()) == 0
    assert np.sum(hardcases._near_singular().flat) >= 1      # rank-deficient -> exact sheet


def test_closed_form_one_colour_equals_oracle():
    rng = np.random.default_rng(0)
    n = 20
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    gs = GaussianSet(rng.normal(0, 0.05, (n, 3)), q, rng.uniform(0.02, 0.05, (n, 3)),
                     np.full(n, 2e-3), np.tile([0.9, 0.6, 0.2], (n, 1)))
    cam = Camera((0, 0, 2), (0, 0, 0), (0, 1, 0), 10.0, (9, 9))
    cf = hardcases.closed_form_one_colour(gs, cam, (0.1, 0.2, 0.3))
    ref = oracle.render(gs, cam, (0.1, 0.2, 0.3))
    assert np.abs(cf - ref).max() < 1e-8
    assert np.abs(cf - (0.1, 0.2, 0.3)).max() > 0.05          # not just background


class Fake:
    family = "realtime"

    def __init__(self, fn):
        self.fn = fn

    def missing(self):
        return None

    def open(self, case):
        fn, gs = self.fn, case.gaussians()

        class S:
            def frame(self, **knobs):
                return fn(case, gs), 1.0

            def close(self):
                pass
        return S()


_EXACT = {}


def _exact(case, gs):
    if case.view not in _EXACT:
        _EXACT[case.view] = oracle.render(gs, case.camera, case.background)
    return _EXACT[case.view].copy()


def test_verdicts():
    def nan(case, gs):
        img = _exact(case, gs)
        img[0, 0, 0] = np.nan
        return img

    def boom(case, gs):
        raise RuntimeError("cannot map the buffer")

    def bright(case, gs):
        return _exact(case, gs) + 0.5

    def off(case, gs):
        return np.clip(_exact(case, gs) + 0.01, 0, 0.95)

    ms = {"exact": Fake(_exact), "nan": Fake(nan), "boom": Fake(boom), "bright": Fake(bright),
          "sorted": Fake(off)}
    res = {r["method"]: r for r in hardcases.run(ms, log=lambda *a: None, only=["empty", "near_singular"])
           if r["case"] == "near_singular"}
    assert res["exact"]["pass"] and res["exact"]["rmse_oracle"] == pytest.approx(0, abs=1e-12)
    assert not res["nan"]["pass"] and not res["nan"]["finite"]
    assert not res["boom"]["pass"] and "cannot map" in res["boom"]["note"]
    assert not res["bright"]["pass"] and not res["bright"]["in_bounds"]
    assert res["sorted"]["in_bounds"] and not res["sorted"]["pass"]   # over its 2e-3 tolerance
