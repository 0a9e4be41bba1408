"""Every realtime method renders the example scenes headless with finite pixels; raymarch
converges to the oracle; the CLI writes EXR/PNG."""
import os

import numpy as np
import pytest

from mi_shellnoise import scene as scene_mod
from mi_shellnoise.camera import Camera
from mi_shellnoise.model import oracle
from mi_shellnoise.model.gaussian import GaussianSet

pytest.importorskip("moderngl")
from realtime.renderer import METHODS, Renderer  # noqa: E402

SCENES = os.path.join(os.path.dirname(__file__), "..", "validation", "scenes")
FAST = ["grass", "rings", "lichen", "explicit"]


def render_all(name, res=(64, 64)):
    sc = scene_mod.load(os.path.join(SCENES, name + ".toml")).with_camera(resolution=res)
    r = Renderer(sc.noise(), sc.camera, sc.background)
    out = {}
    for m in METHODS:
        img = r.render(m)
        assert img.shape == (res[1], res[0], 4) and img.dtype == np.float32
        assert np.isfinite(img).all(), (name, m)
        assert r.last_stats["kernels"] > 0
        out[m] = img
    # every method shows the scene: coverage where sorted (exact where kernels do not
    # interpenetrate) has it, an image mean near sorted's (a black or empty frame fails)
    ref = out["sorted"]
    cover = ref[..., 3] > 0.5
    assert cover.sum() >= 40, name                    # pixels (explicit: 59 of 4096)
    for m, img in out.items():
        c = img[..., 3] > 0.5
        iou = (c & cover).sum() / (c | cover).sum()
        ratio = img[..., :3].mean() / ref[..., :3].mean()
        assert img[..., 3].max() > 0.5 and iou > 0.25 and abs(ratio - 1) < 0.3, \
            (name, m, img[..., 3].max(), iou, ratio)
    # the splatting methods agree on the revealage at the same pixel filter (their measured
    # defaults may differ in footprint and ns)
    same = {"footprint": "box", "ns": 0}
    assert np.abs(r.render("oit", **same)[..., 3] - r.render("sorted", **same)[..., 3]).max() < 1e-4
    return out


@pytest.mark.parametrize("name", FAST)
def test_example_scene_renders(name):
    assert set(render_all(name)) == set(METHODS)     # the checks are in render_all


@pytest.mark.slow
def test_fur_bunny_renders():
    assert set(render_all("fur_bunny")) == set(METHODS)


def test_raymarch_converges_to_the_oracle():
    """Volumetric kernels, no filter: max error falls with the step (stated: < 2e-3 at
    step = sigma_min / 8)."""
    rng = np.random.default_rng(2)
    n = 25
    gs = GaussianSet(rng.uniform(-0.6, 0.6, (n, 3)), np.linalg.qr(rng.normal(size=(n, 3, 3)))[0],
                     rng.uniform(0.05, 0.12, (n, 3)), rng.uniform(0.002, 0.02, n),
                     rng.uniform(0, 1, (n, 3)))
    cam = Camera(origin=(0.2, 0.3, 3.0), resolution=(32, 24))
    bg = (0.1, 0.1, 0.2)
    ref = oracle.render(gs, cam, bg)
    r = Renderer(gs, cam, bg)
    errs = [np.abs(r.render("raymarch", step=s, lowpass=0.0)[..., :3] - ref).max()
            for s in (0.05, 0.00625)]
    assert errs[1] < 2e-3 and errs[1] < errs[0] / 4, errs


def test_cli_writes_exr_and_png(tmp_path, capsys):
    from mi_shellnoise.commands.cli import main
    from mi_shellnoise.imageio import read_exr
    out = tmp_path / "rings.exr"
    rc = main(["realtime", os.path.join(SCENES, "rings.toml"), "-o", str(out), "--method", "oit",
               "--weight", "8", "--resolution", "40", "30", "--png"])
    assert rc == 0
    img, hdr = read_exr(str(out))
    assert img.shape == (30, 40, 4) and np.isfinite(img).all() and hdr["method"] == "oit"
    assert (tmp_path / "rings.png").exists()
    assert "kernels" in capsys.readouterr().out
    assert main(["realtime", os.path.join(SCENES, "rings.toml"), "-o", str(out), "--method",
                 "sorted", "--step", "0.1"]) == 2
