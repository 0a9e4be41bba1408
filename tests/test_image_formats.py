"""Every command that writes an image writes the format its suffix names (.exr: OpenEXR linear,
.png: 8-bit sRGB) or refuses in one line before any work (``imageio.image_format``)."""
import numpy as np
import pytest

from mi_shellnoise import imageio
from mi_shellnoise.scene import example_scene

from test_bad_input import refusal_faults, run_cli

EXPLICIT = example_scene("explicit")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
EXR_MAGIC = b"\x76\x2f\x31\x01"


@pytest.mark.parametrize("name, fmt", [("a.exr", "exr"), ("a.EXR", "exr"), ("d/a.png", "png")])
def test_suffix_names_the_format(name, fmt):
    assert imageio.image_format(name) == fmt


@pytest.mark.parametrize("name, got", [("a.jpg", "'.jpg'"), ("a.tif", "'.tif'"),
                                       ("a", "no suffix"), ("a.exr.bak", "'.bak'")])
def test_other_suffixes_are_one_line_naming_the_option(name, got):
    with pytest.raises(imageio.ImageFormatError) as e:
        imageio.image_format(name, "-o")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"-o: {name}:") and got in msg
    assert ".exr" in msg and ".png" in msg


def test_png_round_trip_keeps_the_header_and_8_bit_srgb(tmp_path):
    img = np.linspace(0, 1, 4 * 5 * 3, dtype=np.float32).reshape(4, 5, 3)
    p = tmp_path / "x.png"
    imageio.write_image(p, img, {"spp": 4, "method": "ea"})
    assert p.read_bytes()[:8] == PNG_MAGIC
    back, hdr = imageio.read_image(p)
    assert hdr == {"spp": "4", "method": "ea"} and imageio.read_header(p) == hdr
    assert np.array_equal(imageio.to_srgb8(back), imageio.to_srgb8(img))   # 8 bits exactly
    e = tmp_path / "x.exr"
    imageio.write_image(e, img, {"spp": 4})
    assert e.read_bytes()[:4] == EXR_MAGIC
    back, hdr = imageio.read_image(e)
    assert np.array_equal(back, img) and hdr["spp"] == "4"


def test_reference_png_output_is_a_png(tmp_path):
    out = tmp_path / "x.png"
    rc, lines, _, _ = run_cli(["reference", EXPLICIT, "-o", out, "--resolution", 16, 12,
                               "--spp", 2, "--quiet"])
    assert rc == 0, lines
    assert out.read_bytes()[:8] == PNG_MAGIC
    img, hdr = imageio.read_image(out)
    assert img.shape == (12, 16, 3) and hdr["spp"] == "2" and hdr["method"] == "ea"
    assert img.max() > img.min()          # the noise is there, not a flat background


def c_reference_jpg(t):
    return ["reference", EXPLICIT, "-o", t / "x.jpg", "--spp", 1], ["--output", "x.jpg", ".jpg"]


def c_reference_no_suffix(t):
    return ["reference", EXPLICIT, "-o", t / "x", "--spp", 1], ["--output", "no suffix"]


def c_reference_tif(t):
    return ["reference", EXPLICIT, "-o", t / "x.tif", "--spp", 1], ["--output", ".tif"]


def c_reference_png_option_not_png(t):
    return ["reference", EXPLICIT, "-o", t / "x.exr", "--png", t / "x.jpg"], ["--png", ".png"]


def c_reference_resume_png(t):
    return ["reference", EXPLICIT, "-o", t / "x.png", "--resume"], ["--resume", "x.png", ".exr"]


def c_sequence_jpg_frames(t):
    return ["render-sequence", EXPLICIT, "-o", t / "f%03d.jpg", "--frames", "0:2"], \
        ["--output", "f000.jpg"]


def c_sequence_preview_not_gif(t):
    return ["render-sequence", EXPLICIT, "-o", t / "f%03d.exr", "--preview", t / "p.mp4"], \
        ["--preview", ".gif"]


def c_sequence_contact_not_png(t):
    return ["render-sequence", EXPLICIT, "-o", t / "f%03d.png", "--contact", t / "c.exr"], \
        ["--contact", ".png"]


CORPUS = {k[2:]: v for k, v in sorted(globals().items()) if k.startswith("c_")}


@pytest.mark.parametrize("case", sorted(CORPUS))
def test_refused_before_any_work(tmp_path, case):
    """Exit 2, one line naming the option and the suffix, nothing written, within the CPU
    bound of the refusal corpus (so before any render)."""
    assert not (f := refusal_faults(tmp_path, CORPUS[case])), f


def test_resume_still_works_for_an_exr(tmp_path):
    out = tmp_path / "x.exr"
    base = ["reference", EXPLICIT, "-o", out, "--resolution", 8, 8, "--pass-spp", 1, "--quiet"]
    assert run_cli(base + ["--spp", 1])[0] == 0
    rc, lines, _, _ = run_cli(base + ["--spp", 2, "--resume"])
    assert rc == 0, lines
    assert imageio.read_header(out)["spp"] == "2" and imageio.read_header(out)["passes"] == "2"
