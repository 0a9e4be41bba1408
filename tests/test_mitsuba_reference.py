"""``shellnoise reference``: progressive passes, EXR header, --resume equals uninterrupted."""
import numpy as np
import pytest

import mi_shellnoise.mitsuba  # noqa: F401  (points Dr.Jit at a usable libLLVM first)
from mi_shellnoise import imageio
from mi_shellnoise.commands import cli
from mi_shellnoise.mitsuba import reference
from mi_shellnoise import scene as scene_mod


@pytest.fixture(scope="module")
def small_scene():
    sc = scene_mod.load(scene_mod.example_scene("explicit"))
    return sc.with_camera(resolution=(24, 16))


def test_resume_equals_uninterrupted(small_scene, tmp_path):
    r = reference.Reference(small_scene, "ea")
    hdr = reference.header_of(small_scene, r.method, 3, 2, r.camera)
    full = tmp_path / "full.exr"
    part = tmp_path / "part.exr"
    reference.run_passes(r, str(full), 8, 2, 3, hdr, quiet=True)
    b = reference.run_passes(r, str(part), 8, 2, 3, hdr, quiet=True, stop_after=2)
    assert b["spp"] == 4
    img, h = imageio.read_exr(str(part))
    assert h["spp"] == "4" and h["passes"] == "2" and h["seed"] == "3"
    assert h["scene_hash"] == small_scene.content_hash()
    c = reference.run_passes(r, str(part), 8, 2, 3, hdr, resume=True, quiet=True)
    assert c["spp"] == 8 and c["passes"] == 4
    ia, _ = imageio.read_exr(str(full))
    ib, hb = imageio.read_exr(str(part))
    assert np.array_equal(ia, ib) and hb["spp"] == "8"
    assert np.all(np.isfinite(ia)) and ia.mean() > 0
    # a different seed is refused on resume
    with pytest.raises(ValueError, match="seed"):
        reference.run_passes(r, str(part), 10, 2, 4, dict(hdr, seed="4"), resume=True, quiet=True)


def test_resume_past_a_short_last_pass_is_the_uninterrupted_render(small_scene, tmp_path):
    """A finished 5-spp render of pass_spp 2 ends with a 1-spp pass; resumed to 12 spp it
    renders that pass again at full length from the mean before it (the EXR's prefix
    layer): 6 passes, the uninterrupted 12-spp render bit for bit, not 7 passes."""
    r = reference.Reference(small_scene, "ea")
    hdr = reference.header_of(small_scene, r.method, 3, 2, r.camera)
    full, part, one = (tmp_path / f"{n}.exr" for n in ("full", "part", "one"))
    reference.run_passes(r, str(full), 12, 2, 3, hdr, quiet=True)
    assert reference.run_passes(r, str(part), 5, 2, 3, hdr, quiet=True)["passes"] == 3
    h = imageio.read_exr(str(part))[1]
    assert (h["spp"], h["passes"], h["prefix_spp"], h["prefix_passes"]) == ("5", "3", "4", "2")
    c = reference.run_passes(r, str(part), 12, 2, 3, hdr, resume=True, quiet=True)
    assert c["spp"] == 12 and c["passes"] == 6
    ia, ib = imageio.read_exr(str(full))[0], imageio.read_exr(str(part))[0]
    assert np.array_equal(ia, ib)
    assert imageio.read_exr(str(part), "prefix")[0] is None          # complete: no prefix
    # a render of one short pass continues from nothing
    reference.run_passes(r, str(one), 1, 2, 3, hdr, quiet=True)
    reference.run_passes(r, str(one), 12, 2, 3, hdr, resume=True, quiet=True)
    assert np.array_equal(imageio.read_exr(str(one))[0], ia)
    # resumed to the spp it has: nothing rendered, the image kept
    assert reference.run_passes(r, str(part), 12, 2, 3, hdr, resume=True,
                                quiet=True)["passes"] == 6


def test_cli_reference(tmp_path):
    out = tmp_path / "e.exr"
    argv = ["reference", scene_mod.example_scene("explicit"), "-o", str(out), "--spp", "4",
            "--pass-spp", "2", "--resolution", "16", "12", "--quiet"]
    assert cli.main(argv) == 0
    img, h = imageio.read_exr(str(out))
    assert img.shape == (12, 16, 3) and h["spp"] == "4" and h["method"] == "ea"
    assert cli.main(argv[:5] + ["8"] + argv[6:] + ["--resume"]) == 0
    assert imageio.read_exr(str(out))[1]["spp"] == "8"


def test_a_pass_is_seeded_by_its_index_and_refused_when_not_finite(tmp_path):
    """Every path that renders passes (run_passes, the farm's tasks, render-sequence frames)
    goes through reference.pass_image: seed pass_seed(seed, k), non-finite pixels refused."""
    class Fake:
        seeds = []

        def render(self, n, seed):
            self.seeds.append(seed)
            img = np.full((2, 3, 3), float(n))
            if seed == reference.pass_seed(5, 2):
                img[1, 2, 0] = np.nan
            return img
    f = Fake()
    img, dt = reference.pass_image(f, 1, 4, 5)
    assert f.seeds == [reference.pass_seed(5, 1)] and img.max() == 4 and dt >= 0
    with pytest.raises(RuntimeError, match="frame 7 pass 2: non-finite"):
        reference.pass_image(f, 2, 4, 5, "frame 7 ")
    with pytest.raises(RuntimeError, match="pass 2: non-finite"):
        reference.run_passes(f, str(tmp_path / "x.exr"), 12, 4, 5, {}, quiet=True)
    # the passes before it were written, never the bad one
    assert imageio.read_exr(str(tmp_path / "x.exr"))[1]["spp"] == "8"
