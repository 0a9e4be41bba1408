"""``shellnoise bench roulette`` on a small lit scene: the values share random numbers (the
same value twice gives the same image: variance ratio exactly 1), every figure is finite and
positive, and bad arguments are refused."""
import argparse

import numpy as np

import mi_shellnoise.mitsuba  # noqa: F401  (libLLVM before the LLVM backend starts)
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")
mi_shellnoise.mitsuba.register()

from mi_shellnoise.commands import bench_roulette  # noqa: E402
from mi_shellnoise.scene import example_scene, load  # noqa: E402


def test_values_share_random_numbers_and_figures_are_finite():
    sc = load(example_scene("grass_lit")).with_camera(resolution=(16, 16))
    rows = bench_roulette.measure(sc, [0.1, 0.1, 0.75], rounds=3, spp=2, seed=5)
    assert [r["value"] for r in rows] == [0.1, 0.1, 0.75]
    assert rows[1]["var_ratio"] == 1.0 and rows[0]["var_ratio"] == 1.0
    for r in rows:
        for k in ("s_per_spp", "time_ratio", "var_per_spp", "var_ratio", "efficiency", "mean"):
            assert np.isfinite(r[k]) and r[k] > 0, (k, r)
    # unbiased: the image means agree (3 x 2 spp over 256 pixels: loose)
    assert abs(rows[2]["mean"] - rows[0]["mean"]) < 0.1 * rows[0]["mean"]


def test_bad_arguments_are_refused():
    p = argparse.ArgumentParser()
    bench_roulette.configure(p)
    assert bench_roulette.run(p.parse_args(["--rounds", "1"])) == 2
