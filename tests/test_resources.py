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
                         cells.split_length(params.cell_size, est["reach"]))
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


def test_long_builds_show_progress(monkeypatch, capsys):
    """The cells and the impulses report progress on stderr (a terminal, or
    SHELLNOISE_PROGRESS=1) once the work has run progress.DELAY seconds; nothing otherwise."""
    from mi_shellnoise import progress
    text = '[mesh]\nshape = "sphere"\nsubdivisions = 3\n[shell]\ncell_size = 0.05\n' + KERNEL
    monkeypatch.setattr(progress, "DELAY", 0.0)
    monkeypatch.setenv("SHELLNOISE_PROGRESS", "1")
    sn = scene_mod.loads(text).noise()
    sn.impulses()
    err = capsys.readouterr().err
    assert "shell cells" in err and "impulses" in err, err
    monkeypatch.setenv("SHELLNOISE_PROGRESS", "")          # stderr is not a terminal here
    scene_mod.loads(text).noise().impulses()
    assert capsys.readouterr().err == ""


# --------------------------------------------------------------------------- process limits

PLANE_5E4 = ('[mesh]\nshape = "plane"\nsize = [1.0, 1.0]\n[shell]\ncell_size = 5e-4\n'
             '[[shell.kernel]]\nscales = [5e-5, 5e-5, 1e-4]\nmass = 1e-4\n')


def test_refused_under_an_address_space_limit_before_allocating(tmp_path):
    """Under prlimit --as=4e9 (RLIMIT_AS) the plane at cell_size 5e-4 (estimated at 4.56 GB
    then, 3.83 GB since pieces split at 4 reach) is refused up front (it ran 500 s to 2.9 GB
    before the budget knew of the limit); the child's peak resident memory stays that of the
    interpreter."""
    import shutil
    if not shutil.which("prlimit"):
        pytest.skip("no prlimit")
    (tmp_path / "p.toml").write_text(PLANE_5E4)
    hwm = tmp_path / "hwm.txt"
    # the command's own peak, read inside it at exit (VmHWM: its image after exec; the
    # kernel's rusage would count the pages of this test process the child was forked from)
    code = ("import atexit, runpy, sys\n"
            "def hwm():\n"
            "    kb = open('/proc/self/status').read().split('VmHWM:')[1].split()[0]\n"
            f"    open({str(hwm)!r}, 'w').write(kb)\n"
            "atexit.register(hwm)\n"
            "sys.argv = ['shellnoise'] + sys.argv[1:]\n"
            "runpy.run_module('mi_shellnoise', run_name='__main__')\n")
    r = subprocess.run(["prlimit", "--as=4000000000", sys.executable, "-c", code, "impulses",
                        str(tmp_path / "p.toml"), "-o", str(tmp_path / "o.npz")],
                       capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": os.getcwd()})
    err = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2 and len(err) == 1, r.stderr
    assert "GB to build, over the memory budget" in err[0] and "address-space limit" in err[0]
    assert "shell.cell_size" in err[0]
    assert int(hwm.read_text()) < 600 * 1024, hwm.read_text()
    assert not (tmp_path / "o.npz").exists()


def test_cgroup_limits_v2_and_v1_every_level(tmp_path):
    """The least that any memory limit of the process's cgroups leaves (its own or a parent's;
    'max' and v1's 2^63 are no limit)."""
    root = tmp_path / "cg"
    v2 = root / "user.slice" / "job"
    v2.mkdir(parents=True)
    (root / "cgroup.controllers").write_text("memory\n")
    (root / "user.slice" / "memory.max").write_text(f"{3 << 30}\n")
    (root / "user.slice" / "memory.current").write_text(f"{1 << 30}\n")
    (v2 / "memory.max").write_text("max\n")
    (v2 / "memory.current").write_text("0\n")
    proc = tmp_path / "cgroup"
    proc.write_text("0::/user.slice/job\n")
    from mi_shellnoise.memory import cgroup_left
    assert cgroup_left(str(root), str(proc)) == 2 << 30                     # the parent's
    v1 = root / "memory" / "box"
    v1.mkdir(parents=True)
    (root / "memory" / "memory.limit_in_bytes").write_text("9223372036854771712\n")
    (v1 / "memory.limit_in_bytes").write_text(f"{1 << 30}\n")
    (v1 / "memory.usage_in_bytes").write_text(f"{1 << 28}\n")
    proc.write_text("4:memory:/box\n0::/user.slice/job\n")
    assert cgroup_left(str(root), str(proc)) == (1 << 30) - (1 << 28)
    proc.write_text("4:memory:/\n")
    assert cgroup_left(str(root), str(proc)) is None                        # no limit


def test_budget_takes_the_least_limit_and_caps_max_memory(monkeypatch):
    from mi_shellnoise import memory
    monkeypatch.setattr(memory, "process_limits", lambda: [(16 << 30, "available"),
                                                              (2 << 30, "cgroup")])
    b, how = resources.budget()
    assert b == 1 << 30 and "cgroup" in how
    resources.set_budget("8G")           # more than the cgroup leaves: capped by it
    b, how = resources.budget()
    assert b == 2 << 30 and "capped" in how
    resources.set_budget("512M")
    assert resources.budget() == (512 << 20, "--max-memory")


def test_a_sparse_obj_and_a_large_npy_are_refused_before_they_are_read(tmp_path):
    """What reading a file costs is estimated from its size (a text mesh's lines counted in
    a stream) and an .npy's header, and refused over the budget before anything is read."""
    from mi_shellnoise.commands.cli import main
    obj = tmp_path / "m.obj"
    with open(obj, "wb") as f:                     # 300 MB of nothing: a sparse file
        f.truncate(300 << 20)
    (tmp_path / "s.toml").write_text('[mesh]\nfile = "m.obj"\n[shell]\ncell_size = 0.1\n'
                                     + KERNEL)
    tracemalloc.start()
    with pytest.raises(scene_mod.SceneError, match="mesh.file: .*m.obj: a text mesh of 300 MB: "
                                                   "reading it needs about 1.03 GB"):
        from mi_shellnoise import settings
        scene_mod.load(str(tmp_path / "s.toml"),
                       settings.Settings(max_memory=512 << 20)).noise()
    assert tracemalloc.get_traced_memory()[1] < 64 << 20
    tracemalloc.stop()
    npy = tmp_path / "d.npy"
    with open(npy, "wb") as f:                     # a header for 1 GiB of float32, then holes
        np.lib.format.write_array_header_1_0(f, {"descr": "<f4", "fortran_order": False,
                                                 "shape": (256, 1024, 1024)})
        f.truncate(f.tell() + (1 << 30))
    (tmp_path / "g.toml").write_text(
        '[mesh]\nshape = "plane"\n[shell]\ncell_size = 0.1\n' + KERNEL + '[fields]\ndensity = '
        '{ type = "grid", bounds = [[0,0,0],[1,1,1]], file = "d.npy" }\n')
    assert main(["impulses", str(tmp_path / "g.toml"), "-o", str(tmp_path / "o.npz"),
                 "--max-memory", "2G"]) == 2
    with pytest.raises(scene_mod.SceneError, match=r"fields.density.file: .*d.npy: its header "
                                                   r"claims shape \(256, 1024, 1024\)"):
        from mi_shellnoise import settings
        scene_mod.load(str(tmp_path / "g.toml"), settings.Settings(max_memory=2 << 30)).noise()
