"""The Pareto plots draw each point's 95 % timing interval; the default in use is recognised
with its defaults filled in; the work axis shows the counted points only."""
import numpy as np
import pytest

from validation import figures, knobs, sweep


def _point(method, kn, ms, ci, flip, work=None, family="realtime"):
    p = {"method": method, "family": family, "knobs": kn, "label": sweep.label(method, kn),
         "ms": ms, "timing": {"ms": ms, "ci": ci, "n": 12, "coverage": 0.96},
         "metrics": {"flip": flip, "rmse": flip / 2, "de_mean": 1.0, "de_p95": 2.0, "ssim": 0.9,
                     "psnr": 30.0},
         "finite": True}
    if work is not None:
        p["work"] = {"gaussian_evaluations": work}
    return p


def _case():
    pts = [_point("oit", {"weight": 0}, 5.0, [3.0, 9.0], 0.02, 1e5),
           _point("sorted", {}, 8.0, [7.5, 8.4], 0.01, 2e5),
           _point("mitsuba_ea", {"spp": 4}, 40.0, [20.0, 90.0], 0.03, family="reference")]
    c = {"name": "s/far", "scene": "s", "view": "far", "points": pts}
    c["fronts"], c["fronts_work"] = sweep.fronts(pts), sweep.fronts(pts, "work")
    return c


def test_each_point_is_drawn_with_its_interval():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    c = _case()
    fig, ax = plt.subplots()
    gids = {}
    figures.draw_panel(ax, c, 0, figures.scene_key([c]), figures.colours(["oit", "sorted",
                       "mitsuba_ea"]), {}, "flip", "ms", gids)
    bars = {}
    for coll in ax.collections:
        gid = coll.get_gid() or ""
        if gid.startswith("ci0_"):
            (seg,) = coll.get_segments()
            bars[int(gid[4:])] = seg
    plt.close(fig)
    assert sorted(bars) == [0, 1, 2]                       # every point, Mitsuba's too
    for i, p in enumerate(c["points"]):
        (x0, y0), (x1, y1) = bars[i]
        assert (x0, x1) == pytest.approx(p["timing"]["ci"]) and y0 == y1 == pytest.approx(
            p["metrics"]["flip"])
    assert "95% 3-9, n=12" in gids["pt0_0"] and "1e+05 Gaussian evaluations" in gids["pt0_0"]


def test_interval_bars_and_svg_ids(tmp_path):
    c = _case()
    xs, lo, hi = figures.interval_bars(c["points"], [0, 1])
    assert xs == [5.0, 8.0] and lo == [2.0, 0.5] and hi == [4.0, pytest.approx(0.4)]
    _, svg = figures.pareto_plot("s", [c], tmp_path / "p.png", {})
    assert all(f'id="ci0_{i}"' in svg for i in range(3))
    _, svg = figures.pareto_plot("s", [c], tmp_path / "w.png", {}, axis="work")
    assert 'id="ci0_' not in svg and 'id="pt0_2"' not in svg   # no interval; Mitsuba not counted
    assert 'id="pt0_0"' in svg and (tmp_path / "w.png").stat().st_size > 1000


def test_default_recognised_with_defaults_filled_in():
    pytest.importorskip("moderngl")
    # the table's default {"footprint": "box", "ns": 0, "weight": 0} is the point {"weight": 0}
    table = {"oit": {"footprint": "box", "ns": 0, "weight": 0}, "sorted": {"footprint": "box"}}
    c = _case()
    assert figures.is_default(c["points"][0], table)
    assert figures.is_default(c["points"][1], table)           # {} = the code's footprint box
    assert not figures.is_default(c["points"][2], table)
    assert knobs.same("oit", {"weight": 0}, {"footprint": "box", "ns": 0, "weight": 0})
    assert not knobs.same("oit", {"weight": 0}, {"weight": 7})
    assert not knobs.same("sorted", {}, {"kernels": 0.5})      # level of detail: other content
    assert knobs.same("mitsuba_ea", {}, {"spp": 1})
    assert knobs.full("oit", {"weight": 0})["supersample"] == 1


def test_tick_labels_are_compact():
    assert [figures.compact(v) for v in (0.02, 16, 1270, 55200, 2e6, 1234567, 3.5e9)] == \
        ["0.02", "16", "1270", "55.2k", "2M", "1.23M", "3.5G"]
    assert np.isfinite(sweep.cost(_case()["points"][0], "work"))
