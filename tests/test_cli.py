"""The shellnoise command: --help everywhere, impulses export, demo on a small scene."""
import subprocess
import sys

import numpy as np
import pytest

from mi_shellnoise.commands import cli
from mi_shellnoise.scene import example_scene, load


def sh(*args):
    return subprocess.run([sys.executable, "-m", "mi_shellnoise", *args],
                          capture_output=True, text=True, timeout=300)


def test_help_on_every_subcommand():
    r = sh("--help")
    assert r.returncode == 0 and all(name in r.stdout for name in cli.SUBCOMMANDS)
    for name in ("demo", "impulses", "bench"):
        r = sh(name, "--help")
        assert r.returncode == 0 and "usage: shellnoise " + name in r.stdout, r.stderr


def test_impulses_export_round_trip(tmp_path):
    out = tmp_path / "g.npz"
    r = sh("impulses", example_scene("explicit"), "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert "memory: definition" in r.stdout
    z = np.load(out, allow_pickle=False)
    sc = load(example_scene("explicit"))
    gs = sc.noise().gaussians()
    assert z["means"].shape == (len(gs), 3) and z["covariances"].shape == (len(gs), 3, 3)
    assert np.allclose(z["covariances"], gs.covariance())
    assert tuple(z["resolution"]) == sc.camera.resolution
    assert np.allclose(z["camera_origin"], sc.camera.origin)
    # the import path reads it back into the same Gaussians
    from mi_shellnoise.scene import load_gaussians_npz
    back = load_gaussians_npz(str(out))
    assert np.allclose(back.covariance(), gs.covariance(), atol=1e-12)


def test_bad_scene_is_one_clear_line(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[shel]\ncell_size = 1\n")
    r = sh("impulses", str(p), "-o", str(tmp_path / "x.npz"))
    assert r.returncode == 2
    assert "bad.toml" in r.stderr and "did you mean 'shell'" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "x.npz").exists()


def test_demo_model_outputs(tmp_path):
    r = sh("demo", example_scene("grass"), "-o", str(tmp_path), "--no-render")
    assert r.returncode == 0, r.stderr
    for f in ("kernels.npz", "density_slice.exr", "density_slice.png", "kernel_preview.png"):
        assert (tmp_path / f).stat().st_size > 0
    from mi_shellnoise import imageio
    img, hdr = imageio.read_exr(str(tmp_path / "density_slice.exr"))
    assert np.all(np.isfinite(img)) and img[..., 3].max() > 0    # the slice cuts blades
    assert not list(tmp_path.glob(".*"))                        # no temporary files left
