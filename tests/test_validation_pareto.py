"""Pareto fronts of (ms, error) points."""
import numpy as np

from validation import pareto


def brute_front(ms, err):
    out = []
    for i in range(len(ms)):
        dom = any((ms[j] <= ms[i] and err[j] <= err[i]) and (ms[j] < ms[i] or err[j] < err[i])
                  for j in range(len(ms)))
        if not dom and np.isfinite(ms[i]) and np.isfinite(err[i]):
            out.append(i)
    return sorted(out)


def test_known_front():
    ms = [1, 2, 3, 4, 5, 2.5]
    err = [0.5, 0.6, 0.2, 0.3, 0.1, 0.2]
    f = pareto.front(ms, err)
    assert f.tolist() == [0, 5, 4]             # (1, .5), (2.5, .2), (5, .1); 3 is dominated by 5
    assert pareto.dominated(ms, err).tolist() == [False, True, True, True, False, False]


def test_matches_brute_force_on_random_points():
    rng = np.random.default_rng(0)
    for _ in range(50):
        n = rng.integers(1, 30)
        ms = rng.integers(0, 8, n).astype(float)
        err = rng.integers(0, 8, n).astype(float)
        assert sorted(pareto.front(ms, err).tolist()) == brute_front(ms, err)


def test_non_finite_points_and_empty():
    f = pareto.front([1, np.nan, 3, 0.5], [1, 0, np.inf, 2])
    assert f.tolist() == [3, 0]
    assert pareto.front([], []).tolist() == []


def test_front_is_monotone_and_fastest_reaching():
    rng = np.random.default_rng(1)
    ms, err = rng.uniform(1, 100, 200), rng.uniform(0, 1, 200)
    f = pareto.front(ms, err)
    assert np.all(np.diff(ms[f]) >= 0) and np.all(np.diff(err[f]) < 0)
    i = pareto.fastest_reaching(ms, err, 0.1)
    ok = err <= 0.1
    assert ms[i] == ms[ok].min()
    assert i in f
    assert pareto.fastest_reaching(ms, err, -1.0) is None


def test_front_labels_neither_overlap_nor_leave_the_axes():
    """Ten long labels along a nearly flat front (the crowded bottom of a real plot): each is
    readable, inside the axes (the previous placer put 3 of these outside)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from validation import figures
    fig, ax = plt.subplots(figsize=(6.2, 5))
    x = np.geomspace(10, 60, 10)
    y = 0.03 * (1 + 0.02 * np.arange(10))
    ax.scatter(x, y)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(0.02, 0.5)
    figures.place_labels(ax, [(a, b, f"{i} sorted ns=8 footprint=box", True)
                              for i, (a, b) in enumerate(zip(x, y))])
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    boxes = [t.get_window_extent(r) for t in ax.texts]
    frame = ax.get_window_extent(r)
    plt.close(fig)
    assert len(boxes) == 10
    assert not any(boxes[i].overlaps(boxes[j]) for i in range(10) for j in range(i))
    assert all(frame.x0 - 1 <= b.x0 and b.x1 <= frame.x1 + 1 and frame.y0 - 1 <= b.y0
               and b.y1 <= frame.y1 + 1 for b in boxes)
