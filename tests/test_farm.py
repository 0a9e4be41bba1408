"""``--farm``: passes, frames and cases as Ray tasks on a local two-worker cluster (127.0.0.1):
bit-identical to one process, a killed worker retried, a killed driver resumed without redoing
finished passes, a failing task stopping the run with one line, Ray missing; the settings
(--allow-path, the budget) on the workers; a head killed mid-run, a stale cluster file, a
client without the cluster's token, a local cluster on loopback only (each in its own
processes: ``ray start --head`` in a temporary folder, the driver a subprocess)."""
import glob
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

if os.environ.get("CI"):
    import ray                                   # CI installs the [farm] extra: never skip there
else:
    ray = pytest.importorskip("ray")

import mi_shellnoise.mitsuba  # noqa: E402,F401  (libLLVM before Mitsuba)
from mi_shellnoise import imageio, scene as scene_mod  # noqa: E402
from mi_shellnoise.commands import cli  # noqa: E402
from mi_shellnoise.mitsuba import reference, reference_farm  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GRASS = os.path.join(ROOT, "validation", "scenes", "grass.toml")

# A cluster that cannot schedule (Ray's memory guard refusing workers on a loaded machine) waits
# forever: fail the test instead of the CI job.
pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def cluster():
    """A local Ray cluster of 2 CPUs (2 worker processes) on 127.0.0.1; its GCS address."""
    if ray.is_initialized():
        ray.shutdown()
    os.environ.setdefault("RAY_worker_niceness", "0")     # as `--farm` starts local clusters
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             logging_level="ERROR", object_store_memory=100 * 2 ** 20,
             _node_ip_address="127.0.0.1")
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


def local_reference(path, res, spp, pass_spp, seed, time_=None):
    sc = scene_mod.load(path).with_camera(resolution=res)
    if time_ is not None:
        sc = sc.with_time(time_)
    r = reference.Reference(sc, "auto")
    img = None
    for k, n in reference.plan_passes(spp, pass_spp):
        img = reference.merge_pass(img, k * pass_spp, r.render(n, reference.pass_seed(seed, k)), n)
    return img


def farm_argv(out, cluster, spp=8, pass_spp=2, res=(32, 32), extra=()):
    return ["reference", GRASS, "-o", str(out), "--spp", str(spp), "--pass-spp", str(pass_spp),
            "--resolution", str(res[0]), str(res[1]), "--seed", "5", "--quiet",
            "--farm", cluster, *extra]


def test_farm_reference_bit_identical(cluster, tmp_path, capsys):
    out = tmp_path / "g.exr"
    assert cli.main(farm_argv(out, cluster, spp=10, pass_spp=2)) == 0   # a short last pass
    img, h = imageio.read_exr(str(out))
    local = local_reference(GRASS, (32, 32), 10, 2, 5)
    assert np.array_equal(img, local)
    assert h["spp"] == "10" and h["passes"] == "5" and h["seed"] == "5"
    assert not os.path.exists(str(out) + ".passes")      # the sidecar goes once complete
    text = capsys.readouterr().out
    # the tracer is built once per worker process, not once per pass
    builds = int(text.split(" tracer builds")[0].rsplit(" ", 1)[-1])
    assert 1 <= builds <= 2 < 5
    assert "worker process(es) took part" in text
    # the same render resumed on one process from a half done farm render: identical too
    part = tmp_path / "p.exr"
    assert cli.main(farm_argv(part, cluster, spp=4, pass_spp=2)) == 0
    assert cli.main(farm_argv(part, cluster, spp=10, pass_spp=2)[:-2] + ["--resume"]) == 0
    assert np.array_equal(imageio.read_exr(str(part))[0], local)


def _ppid(pid):
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[1])


def _worker_pids(title="ray::render_pass"):
    """Workers of this test's cluster running a pass: their raylet is a child of this process
    (other Ray clusters on the machine are left alone)."""
    out = []
    for p in glob.glob("/proc/[0-9]*/cmdline"):
        try:
            with open(p, "rb") as f:
                c = f.read().split(b"\0")[0].decode(errors="replace")
            pid = int(p.split("/")[2])
            if c.startswith(title) and _ppid(_ppid(pid)) == os.getpid():
                out.append(pid)
        except (OSError, ValueError, IndexError):
            continue
    return out


def test_farm_worker_killed_mid_task(cluster, tmp_path):
    out = tmp_path / "k.exr"
    rc = {}
    th = threading.Thread(target=lambda: rc.setdefault(
        "rc", cli.main(farm_argv(out, cluster, spp=12, pass_spp=2, res=(48, 48)))))
    th.start()
    killed = None
    while killed is None and th.is_alive():       # (until a worker runs a pass, or the end)
        pids = _worker_pids()
        if pids:
            killed = pids[0]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.01)
    th.join(120)
    assert killed is not None, "no worker was caught running a pass"
    assert rc.get("rc") == 0
    img, h = imageio.read_exr(str(out))
    assert h["spp"] == "12"
    assert np.array_equal(img, local_reference(GRASS, (48, 48), 12, 2, 5))


def test_farm_driver_killed_resumes(cluster, tmp_path):
    out = tmp_path / "d.exr"
    argv = farm_argv(out, cluster, spp=40, pass_spp=1, res=(64, 64))
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "mi_shellnoise", *argv], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    side = str(out) + ".passes"

    def finished():
        """Passes done: those in the EXR + those waiting in the sidecar."""
        n = len(glob.glob(os.path.join(side, "pass_*.npz")))
        if out.exists():
            try:
                n += int(imageio.read_exr(str(out))[1]["passes"])
            except Exception:
                pass
        return n

    while finished() < 3 and proc.poll() is None:
        time.sleep(0.01)
    assert proc.poll() is None, f"the driver ended before it was killed: {proc.communicate()}"
    proc.kill()                                   # SIGKILL: no cleanup of any kind
    proc.wait()
    before = finished()
    assert 3 <= before < 40
    assert cli.main(argv + ["--resume"]) == 0
    img, h = imageio.read_exr(str(out))
    assert h["spp"] == "40" and h["passes"] == "40"
    assert np.array_equal(img, local_reference(GRASS, (64, 64), 40, 1, 5))


def test_farm_driver_restart_counts(cluster, tmp_path, capsys):
    """The restarted driver renders only the passes that were not finished."""
    out = tmp_path / "c.exr"
    assert cli.main(farm_argv(out, cluster, spp=6, pass_spp=1)) == 0
    full = imageio.read_exr(str(out))[0]
    # simulate a driver that died with passes 0-1 merged and pass 4 finished ahead of them
    assert cli.main(farm_argv(out, cluster, spp=2, pass_spp=1)) == 0
    side = str(out) + ".passes"
    hdr = imageio.read_exr(str(out))[1]
    sc = scene_mod.load(GRASS).with_camera(resolution=(32, 32))
    r = reference.Reference(sc, "ea")
    keep = {k: v for k, v in hdr.items() if k not in ("spp", "passes", "seconds")}
    reference_farm.save_pass(side, 4, r.render(1, reference.pass_seed(5, 4)),
                             dict(keep, **{"pass": 4, "pass_spp_rendered": 1, "seconds": 0.1}))
    # a pass of another render (other seed) in the same folder is ignored, not merged
    reference_farm.save_pass(side, 3, r.render(1, reference.pass_seed(6, 3)),
                             dict(keep, seed="6", **{"pass": 3, "pass_spp_rendered": 1}))
    capsys.readouterr()
    assert cli.main(farm_argv(out, cluster, spp=6, pass_spp=1) + ["--resume"]) == 0
    text = capsys.readouterr().out
    assert "3 rendered, 3 kept from before" in text
    assert np.array_equal(imageio.read_exr(str(out))[0], full)


@pytest.mark.timeout(600)                  # a hang guard (retried without end), not a speed claim
def test_farm_failing_task_stops_with_one_line(cluster, tmp_path, capsys):
    # grass has flat kernels, which the medium refuses: an error raised inside the workers
    rc = cli.main(farm_argv(tmp_path / "m.exr", cluster, extra=("--method", "medium")))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err[-1].startswith("error: ") and "flat kernels" in err[-1] and GRASS in err[-1]


def test_farm_without_ray(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)        # import ray -> ImportError
    rc = cli.main(["reference", GRASS, "-o", str(tmp_path / "x.exr"), "--farm"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "pip install shellnoise[farm]" in err[0]
    assert not (tmp_path / "x.exr").exists()


def test_render_sequence_farm(cluster, tmp_path, capsys):
    from PIL import Image
    pattern = str(tmp_path / "frames" / "%03d.exr")
    argv = ["render-sequence", GRASS, "--frames", "0:3", "--fps", "4", "-o", pattern,
            "--spp", "4", "--pass-spp", "2", "--resolution", "16", "16", "--seed", "2",
            "--quiet", "--farm", cluster]
    assert cli.main(argv) == 0
    assert "3 rendered, 0 already done" in capsys.readouterr().out
    frames = [imageio.read_exr(pattern % i) for i in range(3)]
    # frame i is the reference of the scene at t = i / fps, bit for bit
    assert np.array_equal(frames[1][0], local_reference(GRASS, (16, 16), 4, 2, 2, time_=0.25))
    assert frames[1][1]["time"] == "0.25" and frames[1][1]["frame"] == "1"
    assert not np.array_equal(frames[0][0], frames[2][0])          # the wind moved the grass
    with Image.open(tmp_path / "frames" / "preview.gif") as gif:
        assert gif.n_frames == 3
    assert Image.open(tmp_path / "frames" / "contact_sheet.png").size[0] > 2 * 16
    mtimes = [os.path.getmtime(pattern % i) for i in range(3)]
    os.unlink(pattern % 1)                                         # rerun: only frame 1
    assert cli.main(argv) == 0
    assert "1 rendered, 2 already done" in capsys.readouterr().out
    assert [os.path.getmtime(pattern % i) for i in (0, 2)] == [mtimes[0], mtimes[2]]
    assert np.array_equal(imageio.read_exr(pattern % 1)[0], frames[1][0])
    assert cli.main(argv[:7] + ["frames.exr"] + argv[8:]) == 2     # no frame number


def test_validate_farm_names_each_case_device(cluster, tmp_path):
    from pathlib import Path
    from mi_shellnoise import farm
    from validation import cli as vcli
    scene = Path(ROOT) / "validation" / "scenes" / "explicit.toml"
    suite = {"_path": str(tmp_path / "t.toml"),
             "suite": {"name": "t", "resolution": [12, 12], "warmup": 0, "repeats": 1,
                       "reference": "mitsuba_ea", "reference_spp": 4, "reference_max_spp": 4,
                       "reference_budget_s": 1, "flip_targets": [0.5], "oracle_check": False,
                       "hardcases": False},
             "methods": {"mitsuba_ea": {"spp": [1]}, "oit": {}},
             "scene": [{"name": "explicit", "file": str(scene), "views": ["far", "close"]}]}
    with farm.session(cluster) as f:
        res = vcli.run_suite(suite, tmp_path / "out", tmp_path / "cache", log=lambda *a: None,
                             farm=f)
    assert [c["name"] for c in res["cases"]] == ["explicit/far", "explicit/close"]
    assert not res["problems"]
    md = (tmp_path / "out" / "report.md").read_text()
    for c in res["cases"]:
        assert {p["method"] for p in c["points"]} == {"mitsuba_ea", "oit"}
        w = c["device"]["worker"]
        assert f"measured on farm worker {w}" in md and "llvmpipe" in c["device"]["gl_renderer"]
    assert "worker process(es) took part" in res["farm"]


@pytest.mark.timeout(600)                  # a hang guard (Ray retrying for minutes), no speed claim
def test_farm_unreachable_head_one_line(tmp_path, capsys):
    import socket
    with socket.socket() as s:                    # a loopback port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = cli.main(["reference", GRASS, "-o", str(tmp_path / "x.exr"), "--resolution", "8", "8",
                   "--spp", "1", "--farm", f"127.0.0.1:{port}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "no Ray head answers there" in err[-1]


# --------------------------------------------------------------------------- settings on workers

def test_allow_path_and_budget_reach_the_workers(cluster, tmp_path):
    """A scene whose [[object]] mesh lies outside its folder renders on the farm with
    --allow-path DIR as it does locally (the workers used to refuse it: the sandbox was a
    module global of the driver); every task runs under the driver's settings."""
    from mi_shellnoise import farm, settings
    other = tmp_path / "meshes"
    other.mkdir()
    (other / "rock.obj").write_text("v -0.3 0 -0.3\nv 0.3 0 -0.3\nv 0 0.4 0\nf 1 2 3\n")
    work = tmp_path / "w"
    work.mkdir()
    text = open(GRASS).read() + f'\n[[object]]\nname = "rock"\nfile = "{other / "rock.obj"}"\n'
    (work / "s.toml").write_text(text)
    argv = ["reference", str(work / "s.toml"), "-o", str(work / "o.exr"), "--spp", "2",
            "--pass-spp", "1", "--resolution", "24", "24", "--quiet", "--allow-path", str(other)]
    assert cli.main(argv + ["--farm", cluster]) == 0
    assert cli.main(argv[:3] + [str(work / "l.exr")] + argv[4:]) == 0            # locally
    assert np.array_equal(imageio.read_exr(str(work / "o.exr"))[0],
                          imageio.read_exr(str(work / "l.exr"))[0])
    want = settings.Settings(allow_paths=(str(other),), max_memory=123 << 20)
    with farm.session(cluster, settings=want) as f:
        got = [res for _, res in f.map(settings.current, [(), ()])]
    assert got == [want, want]


# --------------------------------------------------------------------------- heads of their own

def _free_port():
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_of_children():
    import resource
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _head_env(tmp, token):
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env.update(RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=token,
               RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0", RAY_TMPDIR=str(tmp),
               PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return env


@pytest.fixture
def head(tmp_path):
    """A Ray head of its own (``ray start --head`` on 127.0.0.1, its files in tmp_path, a
    token of its own): (address, env of a client with the token, kill())."""
    import secrets
    import shutil
    ray_cli = shutil.which("ray")
    if not ray_cli:
        pytest.skip("no `ray` command")
    token, port = secrets.token_hex(16), _free_port()
    tmp = short_dir()
    env = _head_env(tmp, token)
    r = subprocess.run([ray_cli, "start", "--head", "--port", str(port), "--node-ip-address",
                        "127.0.0.1", "--num-cpus", "2", "--temp-dir", str(tmp),
                        "--include-dashboard", "false", "--disable-usage-stats"],
                       env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]

    def kill():
        """SIGKILL every process of this head (those whose command line names its folder)."""
        for p in glob.glob("/proc/[0-9]*/cmdline"):
            try:
                with open(p, "rb") as f:
                    if str(tmp).encode() in f.read():
                        os.kill(int(p.split("/")[2]), signal.SIGKILL)
            except (OSError, ValueError):
                continue
    try:
        yield f"127.0.0.1:{port}", env, kill
    finally:
        kill()
        shutil.rmtree(tmp, ignore_errors=True)


def short_dir():
    """A folder with a short path (Ray's unix sockets live under it: at most 107 bytes)."""
    import tempfile
    return tempfile.mkdtemp(prefix="snf", dir="/tmp")


def _driver(argv, env, **kw):
    return subprocess.Popen([sys.executable, "-m", "mi_shellnoise", *argv], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _own_lines(err):
    return [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("farm: connected")]


@pytest.mark.timeout(600)                  # a hang guard, no speed claim
def test_a_client_without_the_token_is_refused(head, tmp_path):
    address, env, _ = head
    for client in (dict(env, RAY_AUTH_TOKEN="not-the-token"),
                   {**{k: v for k, v in env.items() if k != "RAY_AUTH_TOKEN"},
                    "HOME": str(tmp_path)}):                   # no ~/.ray/auth_token there
        p = _driver(farm_argv(tmp_path / "x.exr", address, spp=1, pass_spp=1, res=(8, 8)),
                    client)
        out, err = p.communicate()
        lines = _own_lines(err)
        assert p.returncode == 2 and len(lines) == 1, err
        assert "refused this client's token" in lines[0] and address in lines[0]
        assert not (tmp_path / "x.exr").exists()
    # (a client with the token renders: test_farm_head_killed_mid_run_keeps_the_passes_and_resumes)


@pytest.mark.slow
@pytest.mark.timeout(900)                  # a hang guard, no speed claim
def test_farm_head_killed_mid_run_keeps_the_passes_and_resumes(head, tmp_path):
    """The head dies mid-run: one line (not Ray's minute of retries and its own text, exit 1),
    exit 2, the finished passes kept; --resume (here on one process) completes the render bit
    for bit."""
    address, env, kill = head
    out = tmp_path / "d.exr"
    argv = farm_argv(out, address, spp=40, pass_spp=1, res=(48, 48))
    p = _driver(argv, env)
    side = str(out) + ".passes"

    def finished():
        n = len(glob.glob(os.path.join(side, "pass_*.npz")))
        with __import__("contextlib").suppress(Exception):
            n += int(imageio.read_exr(str(out))[1]["passes"])
        return n

    while finished() < 3 and p.poll() is None:
        time.sleep(0.05)
    assert p.poll() is None, p.communicate()
    kill()
    _, err = p.communicate()
    lines = _own_lines(err)
    assert p.returncode == 2 and len(lines) == 1, err
    assert "stopped answering" in lines[0] and "--resume" in lines[0], lines
    kept = finished()
    assert 3 <= kept < 40 and f"the {kept} finished pass" in lines[0]
    assert cli.main(argv[:-2] + ["--resume"]) == 0                  # no --farm: one process
    img, h = imageio.read_exr(str(out))
    assert h["spp"] == "40" and h["passes"] == "40"
    assert np.array_equal(img, local_reference(GRASS, (48, 48), 40, 1, 5))


def test_a_stale_cluster_file_is_one_line_not_a_hang(tmp_path):
    """A bare --farm while Ray's cluster file names a head that is gone: Ray retried it for
    minutes (the reachability check ran only for an address given); a bounded wait, one
    line."""
    (tmp_path / "ray").mkdir()
    (tmp_path / "ray" / "ray_current_cluster").write_text(f"127.0.0.1:{_free_port()}")
    env = _head_env(tmp_path, "unused")
    before = _cpu_of_children()
    p = _driver(["reference", GRASS, "-o", str(tmp_path / "x.exr"), "--spp", "1", "--farm"], env)
    _, err = p.communicate()
    lines = _own_lines(err)
    assert p.returncode == 2 and len(lines) == 1, err
    assert "ray_current_cluster" in lines[0] and "no Ray head answers there" in lines[0]
    assert _cpu_of_children() - before < 30


LISTENERS = r"""
import os, subprocess, sys
from mi_shellnoise import farm
with farm.session("", workers=1) as f:
    mine, todo = set(), [os.getpid()]
    while todo:                          # this process and every process it started
        p = todo.pop()
        mine.add(p)
        for t in os.listdir(f"/proc/{p}/task"):
            try:
                todo += [int(c) for c in open(f"/proc/{p}/task/{t}/children").read().split()]
            except OSError:
                pass
    ss = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True).stdout
    print("\n".join(l for l in ss.splitlines() if any(f"pid={p}," in l for p in mine)))
"""


def test_a_local_cluster_listens_on_loopback_only(tmp_path):
    """`--farm` without an address starts a cluster whose GCS, raylet, workers and agents
    listen on 127.0.0.1, not on every interface."""
    import shutil
    if not shutil.which("ss"):
        pytest.skip("no `ss`")
    import shutil as sh
    tmp = short_dir()
    env = _head_env(tmp, "unused")
    env.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER")
    env.pop("RAY_AUTH_TOKEN")
    env["HOME"] = tmp                               # a token of its own (Ray makes one)
    try:
        r = subprocess.run([sys.executable, "-c", LISTENERS], env=env, capture_output=True,
                           text=True)
    finally:
        sh.rmtree(tmp, ignore_errors=True)
    assert r.returncode == 0, r.stderr[-2000:]
    listen = [ln.split()[3] for ln in r.stdout.splitlines() if ln.strip()]
    assert len(listen) >= 3, r.stdout                    # GCS, raylet, a worker at least
    assert all(a.startswith(("127.0.0.1:", "[::ffff:127.0.0.1]:")) for a in listen), listen
