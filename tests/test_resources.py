"""The resource estimate (mi_shellnoise.resources): work that cannot fit is refused before it
starts, fast and with little memory, naming the estimate, the budget and the key; estimates
match what is built; the budget option works."""
import os
import subprocess
import sys
import time
import tracemalloc

import numpy as np
import pytest

from mi_shellnoise import resources, scene as scene_mod

KERNEL = "[[shell.kernel]]\nscales = [0.0035, 0.0035, 0.009]\nmass = 3.0e-4\n"
BAD = {   # file stem -> (scene text, the key the message must name)
    "plane": ('[mesh]\nshape = "plane"\nsize = [1.0, 1.0]\n[shell]\ncell_size = 1e-4\n',
              "shell.cell_size"),
    "scaled": ('[mesh]\nfile = "bunny"\nscale = 1e6\n[shell]\ncell_size = 0.06\n', "mesh.scale"),
    "sphere": ('[mesh]\nshape = "sphere"\nsubdivisions = 12\n[shell]\ncell_size = 0.06\n',
               "mesh.subdivisions"),
    "divisions": ('[mesh]\nshape = "plane"\ndivisions = 100000\n[shell]\ncell_size = 0.06\n',
                  "mesh.divisions"),
    "height": ('[mesh]\nfile = "bunny"\n[shell]\ncell_size = 0.06\nheight = [0.0, 5.0]\n',
               "shell.height"),
    "translate": ('[mesh]\nfile = "bunny"\ntranslate = [1e308, 0, 0]\n[shell]\n'
                  'cell_size = 0.06\n', "mesh.translate"),
}


@pytest.fixture(autouse=True)
def default_budget():
    resources.set_budget(None)
    yield
    resources.set_budget(None)


@pytest.mark.parametrize("name", sorted(BAD))
def test_refused_fast_with_little_memory(tmp_path, name):
    text, key = BAD[name]
    path = tmp_path / f"{name}.toml"
    path.write_text(text + KERNEL)
    tracemalloc.start()
    t = time.process_time()              # CPU seconds: a loaded machine does not change them
    with pytest.raises(scene_mod.SceneError) as e:
        scene_mod.load(str(path)).noise()
    dt = time.process_time() - t
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    msg = str(e.value)
    assert dt < 2.0 and peak < 100e6, (dt, peak)
    # refused by the estimate (budget, cap, 32-bit coordinates) or by the scene's own
    # range of the key (the loader rejects some of these values before any estimate)
    assert "\n" not in msg and msg.startswith(str(path)) and key in msg, msg


def test_cli_exits_2_with_one_line(tmp_path):
    text, key = BAD["sphere"]
    (tmp_path / "s.toml").write_text(text + KERNEL)
    out = tmp_path / "s.npz"
    r = subprocess.run([sys.executable, "-m", "mi_shellnoise", "impulses", str(tmp_path / "s.toml"),
                        "-o", str(out)], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert r.returncode == 2
    err = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert len(err) == 1 and "mesh.subdivisions" in err[0] and "budget" in err[0], r.stderr
    assert not out.exists()


def test_max_memory_option(tmp_path):
    (tmp_path / "g.toml").write_text('[mesh]\nshape = "sphere"\nsubdivisions = 3\n[shell]\n'
                                     'cell_size = 0.05\n' + KERNEL)
    from mi_shellnoise.commands.cli import main
    out = tmp_path / "g.npz"
    assert main(["impulses", str(tmp_path / "g.toml"), "-o", str(out), "--max-memory", "1M"]) == 2
    assert not out.exists()
    assert main(["impulses", str(tmp_path / "g.toml"), "-o", str(out), "--max-memory", "4G"]) == 0
    assert out.exists()
    assert resources.parse_bytes("1.5G") == int(1.5 * 2 ** 30)
    with pytest.raises(ValueError, match="max-memory"):
        resources.parse_bytes("lots")


@pytest.mark.parametrize("text", [
    '[mesh]\nfile = "bunny"\n[shell]\ncell_size = 0.1\nheight = [0.0, 0.02]\n',
    '[mesh]\nshape = "plane"\nsize = [2.0, 1.0]\ndivisions = 3\n[shell]\ncell_size = 0.05\n',
    '[mesh]\nshape = "torus"\n[shell]\ncell_size = 0.04\nimpulses_per_cell = 3.0\n',
])
def test_estimates_match_what_is_built(text):
    sc = scene_mod.loads(text + KERNEL)
    mesh, params = sc.load_mesh(), sc.params()
    est = resources.estimate(mesh, params, 1)
    sn = sc.noise()
    n_imp = len(sn.impulses())
    assert 0.9 < est["cells"][0] / len(sn) < 1.3, (est["cells"][0], len(sn))
    assert 0.9 < est["impulses"][0] / n_imp < 1.3, (est["impulses"][0], n_imp)
    from mi_shellnoise.model import cells
    pv, _ = cells._split(np.asarray(mesh.vertices), np.asarray(mesh.faces),
                            cells.SPLIT * params.cell_size)
    assert est["pieces"][0] == len(pv)


@pytest.mark.parametrize("sizes", [(1.2e-2, 8.4e-3),     # 27k and 54k cells: seconds
                                   pytest.param((8e-3, 5.6e-3), marks=pytest.mark.slow)])
def test_cell_building_memory_per_cell(monkeypatch, sizes):
    """Peak traced memory of building cells: the records plus a bounded working set (chunks
    made small here, so that two small shells measure the bytes per record alone; the slow
    run measures shells of 59k and 121k cells)."""
    from mi_shellnoise.model import cells, meshes
    import trimesh
    m = meshes.load_mesh("bunny")
    m = trimesh.Trimesh(np.asarray(m.vertices) * 0.1, m.faces, process=False)
    monkeypatch.setattr(cells, "PAIR_CHUNK", 1 << 14)
    peaks = []
    for h in sizes:
        tracemalloc.start()
        cl = cells.shell_cells(m, h)
        peaks.append((len(cl), tracemalloc.get_traced_memory()[1]))
        tracemalloc.stop()
        del cl
    (n0, p0), (n1, p1) = peaks
    per_cell = (p1 - p0) / (n1 - n0)
    assert n1 > 1.8 * n0 and per_cell < resources.RECORD_BYTES, (n0, n1, per_cell)
    assert p1 < n1 * resources.RECORD_BYTES + 50e6, p1


def test_realtime_generator_refuses_before_allocating():
    """The GPU generator counts the impulses first and checks their buffers against the
    budget before allocating them."""
    pytest.importorskip("moderngl")
    from realtime.renderer import Renderer
    sc = scene_mod.loads('[mesh]\nshape = "sphere"\nsubdivisions = 3\n[shell]\ncell_size = 0.05\n'
                         'impulses_per_cell = 4.0\n' + KERNEL)
    sn = sc.noise()
    n = len(sn.impulses())
    resources.set_budget(n * 50)               # under the n x (96 + 80) bytes of the buffers
    with pytest.raises(resources.ResourceError, match="impulses_per_cell"):
        Renderer(sn, sc.camera)
    resources.set_budget(n * 1000)
    assert abs(Renderer(sn, sc.camera).generator.n_impulses - n) <= max(1, n // 10000)
