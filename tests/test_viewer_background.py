"""The background reference job: a child process, progress from its EXR, never blocking."""
import os
import sys
import textwrap
import time

import numpy as np
import pytest

import mi_shellnoise.mitsuba  # noqa: F401  (points Dr.Jit at a usable libLLVM first)
from mi_shellnoise import scene as scene_mod
from mi_shellnoise.viewer.background import ReferenceJob, compare
from mi_shellnoise.viewer.edits import Document

SCENES = os.path.join(os.path.dirname(__file__), "..", "validation", "scenes")

# a stand-in for `shellnoise reference` with its interface: progressive passes written
# atomically to the EXR with the spp done in the header, tqdm-like progress on stderr
STAND_IN = textwrap.dedent("""
    import sys, time, numpy as np
    from mi_shellnoise import imageio, scene
    a = sys.argv[1:]
    sc = scene.load(a[0]); out = a[a.index("-o") + 1]; spp = int(a[a.index("--spp") + 1])
    step = int(a[a.index("--pass-spp") + 1])
    if sc.shell.get("seed") == 666:
        print("boom: bad scene", file=sys.stderr); sys.exit(1)
    w, h = sc.camera.resolution
    gate = a[a.index("--gate") + 1] if "--gate" in a else None
    for done in range(step, spp + 1, step):
        if gate and done > step:      # the test lets each later pass go by creating a file
            import os
            while not os.path.exists(f"{gate}{done}"):
                time.sleep(0.01)
        time.sleep(0.05)
        img = np.full((h, w, 3), 0.25, np.float32)
        imageio.write_exr(out, img, {"spp": done})
        print(f"{out}: {done}/{spp} spp", file=sys.stderr, end="\\r", flush=True)
""")


@pytest.fixture
def doc(tmp_path):
    p = tmp_path / "grass.toml"
    text = open(os.path.join(SCENES, "grass.toml")).read().replace(
        "resolution = [256, 256]", "resolution = [40, 32]")
    p.write_text(text)
    return Document(str(p))


def stand_in(tmp_path):
    f = tmp_path / "stand_in.py"
    f.write_text(STAND_IN)
    return [sys.executable, str(f)]


def _poll_until(job, cond):
    """Poll until ``cond()`` (a hang is caught by the test's timeout, not by a wall-time
    bound here: a loaded machine may take long)."""
    while not cond():
        job.poll()
        time.sleep(0.01)


@pytest.mark.timeout(600)                  # a hang guard, no speed claim
def test_job_progress_without_blocking(doc, tmp_path):
    """The child renders pass 2 and then waits for the test to let it go on: the viewer sees
    each intermediate pass while the child is still running, so poll() cannot be blocking."""
    gate = str(tmp_path / "go")
    job = ReferenceJob(stand_in(tmp_path))
    cam = doc.scene.camera
    job.start(doc, cam, spp=8, pass_spp=2, extra=["--gate", gate])
    assert job.running and job.proc.poll() is None      # returned before the child finished
    for done in (2, 4, 6):
        _poll_until(job, lambda: job.spp_done >= done and job.progress >= done / 8)
        assert job.spp_done == done and job.running and job.proc.poll() is None
        assert job.progress == pytest.approx(done / 8)
        open(f"{gate}{done + 2}", "w").close()
    _poll_until(job, lambda: not job.running)
    assert job.state == "done" and job.progress == 1.0 and job.spp_done == 8
    assert job.image.shape == (32, 40, 3) and np.all(job.image == 0.25)
    # the temporary scene is the document's state with the view as camera
    tmp_scene = os.path.join(job._dir, "grass.toml")
    assert scene_mod.load(tmp_scene).camera.resolution == (40, 32)
    job.cleanup()
    assert not os.path.exists(tmp_scene)


@pytest.mark.timeout(600)
def test_job_failure_and_cancel(doc, tmp_path):
    job = ReferenceJob(stand_in(tmp_path))
    doc.set_shell(seed=666)
    job.start(doc, doc.scene.camera, spp=4, pass_spp=2)
    assert job.wait() == "failed" and "boom" in job.log
    doc.set_shell(seed=1)
    job.start(doc, doc.scene.camera, spp=400, pass_spp=2)
    job.cancel()
    assert job.state == "cancelled" and job.proc.poll() is not None
    job.cleanup()


def test_compare_maps():
    ref = np.full((16, 16, 3), 0.5)
    img = ref.copy()
    img[4:8, 4:8] = 0.9
    c = compare(ref, np.concatenate([img, np.ones((16, 16, 1))], -1))
    assert c["abs"].shape == (16, 16) and c["abs"][5, 5] == pytest.approx(0.4)
    assert c["abs"][0, 0] == 0 and 0 < c["flip"] < 1 and c["flip_map"][5, 5] > c["flip_map"][0, 0]
    assert compare(ref, ref)["flip"] == 0


@pytest.mark.timeout(900)
def test_real_reference_of_the_current_view(doc):
    """``shellnoise reference`` run by the job, compared with the realtime frame."""
    pytest.importorskip("mitsuba")
    from realtime import Renderer, context
    job = ReferenceJob()
    doc.set_gaussian(0, colour=[0.5, 0.4, 0.1])         # an unsaved edit is rendered too
    job.start(doc, doc.scene.camera, spp=4, pass_spp=2)
    assert job.wait() == "done", job.log
    assert job.image.shape == (32, 40, 3) and np.all(np.isfinite(job.image))
    sc = scene_mod.from_dict(doc.raw(), doc.path)
    frame = Renderer(sc.noise(), sc.camera, sc.background, ctx=context.create()).render("sorted")
    c = compare(job.image, frame)
    # 4 spp of the exact tracer against sorted splatting at 40 x 32 (sub-pixel blades: FLIP
    # about 0.22 at 80 x 64 and 0.09 at 256 x 256 with 16 spp): close, and much closer than
    # the background alone
    empty = np.broadcast_to(np.asarray(sc.background, np.float32), frame[..., :3].shape)
    assert 0 < c["flip"] < 0.5 * compare(job.image, empty)["flip"], c["flip"]
    job.cleanup()
