"""The meadow showcase (``mi_shellnoise/scenes/meadow.toml``): about 1e8 blades by the
estimate, far over a 4 GB address space as explicit Gaussians, printed without building
anything; rendered by render-time generation within 4.5 GB (``-m slow``)."""
from __future__ import annotations

import os
import re
import resource
import shutil
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def shellnoise(*args, limit_as=None, timeout=1200):
    cmd = [sys.executable, "-m", "mi_shellnoise", *args]
    if limit_as is not None:
        cmd = [shutil.which("prlimit"), f"--as={int(limit_as)}", *cmd]
    env = dict(os.environ, PYTHONPATH=ROOT)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)


@pytest.mark.skipif(shutil.which("prlimit") is None, reason="needs prlimit (util-linux)")
def test_meadow_estimate_without_building(tmp_path):
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = shellnoise("impulses", "meadow", "--estimate", limit_as=4e9)
    cpu = sum(getattr(resource.getrusage(resource.RUSAGE_CHILDREN), k) - getattr(before, k)
              for k in ("ru_utime", "ru_stime"))
    assert r.returncode == 0, r.stderr
    m = re.search(r"meadow.toml: at most \S+ cells, \S+ impulses, (\S+) Gaussians", r.stdout)
    assert m and float(m.group(1)) >= 1e8
    assert "noise[0] (fur_bunny_lit)" in r.stdout
    over = re.search(r"explicit Gaussians are ([\d.]+)x over it", r.stdout)
    assert over and float(over.group(1)) > 3, r.stdout
    assert cpu < 60                      # nothing built: the estimate is arithmetic
    up = shellnoise("reference", "meadow", "-o", str(tmp_path / "u.exr"), "--generation",
                    "upfront", limit_as=4e9)
    assert up.returncode == 2 and "--generation render" in up.stderr, up.stderr
    assert len(up.stderr.strip().splitlines()) == 1 and not (tmp_path / "u.exr").exists()
    rt = shellnoise("realtime", "meadow", "-o", str(tmp_path / "x.png"))
    assert rt.returncode == 2 and "renders one noise only" in rt.stderr, rt.stderr
    assert not (tmp_path / "x.png").exists()


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("prlimit") is None, reason="needs prlimit (util-linux)")
def test_meadow_renders_within_4_5_gb(tmp_path):
    out = tmp_path / "meadow.exr"
    r = shellnoise("reference", "meadow", "-o", str(out), "--resolution", "96", "54",
                   "--spp", "1", "--quiet", limit_as=4.5e9)
    assert r.returncode == 0, r.stderr
    assert "generated" in r.stdout and "pool peak" in r.stdout
    from mi_shellnoise import imageio
    img = imageio.read_exr(str(out))[0][..., :3]
    assert img.shape == (54, 96, 3) and np.all(np.isfinite(img))
    sky, ground = img[:8].mean(), img[-16:].mean()
    assert sky > ground > 0              # a sky above lit grass, no black frame
