"""The shellnoise command: --help of every subcommand, impulses export, demo on a small scene."""
import subprocess
import sys

import numpy as np
import pytest

from mi_shellnoise.commands import cli
from mi_shellnoise.scene import example_scene, load


def sh(*args):
    return subprocess.run([sys.executable, "-m", "mi_shellnoise", *args],
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("name", list(cli.SUBCOMMANDS))
def test_help_on_every_subcommand(name, capsys):
    """Each of cli.SUBCOMMANDS prints its usage with the options its module configures;
    ``main(argv)`` leaves ``sys.argv`` as it was (no module global carries the command)."""
    before = list(sys.argv)
    with pytest.raises(SystemExit) as e:
        cli.main([name, "--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0 and f"usage: shellnoise {name}" in out
    assert sys.argv == before
    parser = cli.build_parser([name, "--help"])
    sub = next(a for a in parser._actions if a.dest == "command").choices[name]
    own = [a for a in sub._actions if a.dest not in ("help",)]
    assert own, f"{name}: configure() added no arguments"
    assert all(o in out for a in own for o in a.option_strings[:1])


def test_top_level_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    assert all(name in out for name in cli.SUBCOMMANDS)


def test_impulses_export_round_trip(tmp_path):
    out = tmp_path / "g.npz"
    r = sh("impulses", example_scene("explicit"), "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert "memory: definition" in r.stdout
    sc = load(example_scene("explicit"))
    gs = sc.noise().gaussians()
    # the import path reads it back into the same Gaussians, kernels and camera
    from mi_shellnoise import gaussian_file
    back = gaussian_file.read(str(out))
    assert np.allclose(back.covariance(), gs.covariance(), atol=1e-12)
    assert np.array_equal(back.impulse, gs.impulse) and back.truncation == gs.truncation
    cam, bg = gaussian_file.read_camera(str(out))
    assert cam == sc.camera and bg == tuple(sc.background)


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
