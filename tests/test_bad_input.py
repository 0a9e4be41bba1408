"""Hostile and careless input, the way a new user (or a scene received from someone else) gets
it wrong: every case is refused with exit status 2 and exactly one line on stderr naming the
file and the key, in under 2 s of CPU with bounded memory, and leaves every file as it was (no
output, no temporary file). Files are generated in tmp_path; the CLI runs in-process.

Also here: what outputs promise (never over an input or a special file, the umask's mode,
no temporary file after a kill -9 and a rerun), the sandbox (``--allow-path``), images
checked before they are written, ``validate``'s exit status.
"""
import contextlib
import hashlib
import io
import os
import stat
import struct
import subprocess
import sys
import textwrap
import time
import tracemalloc
import warnings
import zlib

import numpy as np
import pytest

import trimesh  # noqa: F401  (imported once here, not inside a timed case)
from PIL import Image  # noqa: F401

from mi_shellnoise import files, imageio
from mi_shellnoise import scene as _scene  # noqa: F401  (scipy: imported once, not timed)
from mi_shellnoise.commands import cli

for _mod in ("mi_shellnoise.commands.reference", "realtime.cli", "validation.cli"):
    with contextlib.suppress(ImportError):      # the commands' own imports, outside the timing
        __import__(_mod)

PLANE = textwrap.dedent("""
    [mesh]
    shape = "plane"
    size = [1.0, 1.0]
    [shell]
    cell_size = 0.1
    impulses_per_cell = 1.0
    [[shell.kernel]]
    scales = [0.01, 0.01, 0.02]
    mass = 1e-4
    [camera]
    origin = [0.0, 2.0, 2.0]
    target = [0.0, 0.0, 0.0]
    resolution = [16, 16]
""")
EXPLICIT = textwrap.dedent("""
    [impulses]
    file = "g.npz"
    [camera]
    origin = [0.0, 0.0, 1.0]
    resolution = [16, 16]
""")
MAX_CPU_S = 2.0
MAX_PEAK_BYTES = 1 << 30


# --------------------------------------------------------------------------- helpers

def snapshot(root) -> dict:
    """Every file under root (hidden ones too): name -> (mode, size, sha256)."""
    out = {}
    for d, _, fs in os.walk(root):
        for f in fs:
            p = os.path.join(d, f)
            st = os.lstat(p)
            if stat.S_ISREG(st.st_mode):
                with open(p, "rb") as fh:
                    out[p] = (st.st_mode, st.st_size, hashlib.sha256(fh.read()).hexdigest())
            else:
                out[p] = (st.st_mode, None, None)
    return out


def run_cli(argv):
    """(exit status, stderr lines (warnings included), CPU seconds, peak traced bytes)."""
    err = io.StringIO()
    tracemalloc.start()
    t = time.process_time()
    with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stderr(err), \
            contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("always")
        rc = cli.main([str(a) for a in argv])
    cpu = time.process_time() - t
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
    lines += [f"warning: {w.message}" for w in caught]
    return rc, lines, cpu, peak


def scene(tmp, text, name="s.toml"):
    p = tmp / name
    p.write_text(text)
    return p


def plane(tmp, old=None, new=None, extra="", name="s.toml"):
    """The PLANE scene with ``old`` replaced by ``new`` and ``extra`` appended."""
    text = PLANE if old is None else PLANE.replace(old, new)
    assert old is None or old in PLANE
    return scene(tmp, text + extra, name)


def gaussians_npz(path, **edit):
    a = dict(means=np.zeros((2, 3)), covariances=np.tile(np.eye(3) * 1e-4, (2, 1, 1)),
             masses=np.full(2, 1e-4), colours=np.ones((2, 3)))
    a.update(edit)
    np.savez(path, **a)


def npy_claiming(path, shape, descr="<f8"):
    """An .npy whose header claims ``shape`` and that holds no data."""
    with open(path, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": descr, "fortran_order": False,
                                                 "shape": shape})


def png_claiming(path, w, h):
    """A PNG of a few bytes whose header claims w x h pixels (a decompression bomb)."""
    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) +
                     chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b""))


def grid_field(file):
    return f'\n[fields]\ndensity = {{ type = "grid", bounds = [[0,0,0],[1,1,1]], file = "{file}" }}\n'


def profile(spec):
    return ("cell_size = 0.1", f"cell_size = 0.1\nprofile = {spec}")


# --------------------------------------------------------------------------- the corpus
# id -> build(tmp) returning (argv, [substrings the one line must hold: file and key])

def c_npy_8tb(t):
    npy_claiming(t / "big.npy", (1_000_000, 1_000_000))
    return ["impulses", plane(t, extra=grid_field("big.npy")), "-o", t / "o.npz"], \
        ["s.toml", "fields.density.file", "big.npy", "claims"]


def c_npy_empty(t):
    (t / "e.npy").write_bytes(b"")
    return ["impulses", plane(t, extra=grid_field("e.npy")), "-o", t / "o.npz"], \
        ["s.toml", "fields.density.file", "e.npy"]


def c_npy_truncated(t):
    np.save(t / "d.npy", np.ones((4, 4, 4)))
    data = (t / "d.npy").read_bytes()
    (t / "d.npy").write_bytes(data[:-100])
    return ["impulses", plane(t, extra=grid_field("d.npy")), "-o", t / "o.npz"], \
        ["s.toml", "fields.density.file", "truncated"]


def c_npy_complex(t):
    np.save(t / "c.npy", np.ones((2, 2, 2), np.complex128))
    return ["impulses", plane(t, extra=grid_field("c.npy")), "-o", t / "o.npz"], \
        ["s.toml", "fields.density.file", "expected numbers"]


def c_npz_truncated(t):
    gaussians_npz(t / "full.npz")
    data = (t / "full.npz").read_bytes()
    (t / "g.npz").write_bytes(data[: len(data) // 2])
    return ["impulses", scene(t, EXPLICIT), "-o", t / "o.npz"], ["s.toml", "impulses.file", "g.npz"]


def c_npz_member_claims_8tb(t):
    import zipfile
    with zipfile.ZipFile(t / "g.npz", "w") as z:
        for k in ("covariances", "masses", "colours"):
            buf = io.BytesIO()
            np.save(buf, np.zeros(1))
            z.writestr(k + ".npy", buf.getvalue())
        buf = io.BytesIO()
        np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False,
                                                   "shape": (10 ** 12, 3)})
        z.writestr("means.npy", buf.getvalue())
    return ["impulses", scene(t, EXPLICIT), "-o", t / "o.npz"], ["s.toml", "impulses.file", "means"]


def c_npz_negative_colours(t):
    gaussians_npz(t / "g.npz", colours=-np.ones((2, 3)))
    return ["impulses", scene(t, EXPLICIT), "-o", t / "o.npz"], ["s.toml", "impulses.file", "colours"]


def c_npz_indefinite(t):
    gaussians_npz(t / "g.npz", covariances=np.tile(np.diag([1e-4, 1e-4, -1e-4]), (2, 1, 1)))
    return ["impulses", scene(t, EXPLICIT), "-o", t / "o.npz"], ["s.toml", "covariances[0]", "indefinite"]


def c_npz_asymmetric(t):
    c = np.tile(np.eye(3) * 1e-4, (2, 1, 1))
    c[:, 0, 1] = 5e-5
    gaussians_npz(t / "g.npz", covariances=c)
    return ["impulses", scene(t, EXPLICIT), "-o", t / "o.npz"], ["s.toml", "covariances[0]", "symmetric"]


def c_npz_mass_overflow(t):
    gaussians_npz(t / "g.npz", masses=np.full(2, 1e308))
    return ["impulses", scene(t, EXPLICIT), "-o", t / "o.npz"], ["s.toml", "masses[0]", "1e+06"]


def c_png_bomb(t):
    png_claiming(t / "p.png", 20000, 20000)
    return ["impulses", plane(t, *profile('{ type = "image", file = "p.png" }')), "-o", t / "o.npz"], \
        ["s.toml", "shell.profile.file", "p.png", "pixels"]


def c_kernel_name_number(t):
    text = '[[impulse]]\nposition = [0, 0, 0]\nkernel = 1\n[[kernels.a]]\nscales = [0.1, 0.1, 0.1]\n'
    return ["impulses", scene(t, text), "-o", t / "o.npz"], ["s.toml", "impulse[0].kernel"]


def c_checker_inf(t):
    return ["impulses", plane(t, *profile('{ type = "checker", cells = inf }')), "-o", t / "o.npz"], \
        ["s.toml", "shell.profile.cells", "integer"]


def c_stripes_angle_inf(t):
    return ["impulses", plane(t, *profile('{ type = "stripes", angle = inf }')), "-o", t / "o.npz"], \
        ["s.toml", "shell.profile.angle"]


def c_spot_radius_string(t):
    return ["impulses", plane(t, *profile('{ type = "spot", radius = "a" }')), "-o", t / "o.npz"], \
        ["s.toml", "shell.profile.radius"]


def c_formula_400_digits(t):
    return ["impulses", plane(t, extra='\n[fields]\ndensity = "' + "9" * 400 + ' * x"\n'),
            "-o", t / "o.npz"], ["s.toml", "fields.density", "range"]


def c_grid_bounds_inf(t):
    extra = '\n[fields]\ndensity = { type = "grid", bounds = [[0,0,0],[inf,1,1]], values = [[[1.0]]] }\n'
    return ["impulses", plane(t, extra=extra), "-o", t / "o.npz"], ["s.toml", "fields.density.bounds"]


def c_grid_bounds_shape(t):
    extra = '\n[fields]\ndensity = { type = "grid", bounds = [0, 1], values = [[[1.0]]] }\n'
    return ["impulses", plane(t, extra=extra), "-o", t / "o.npz"], ["s.toml", "fields.density.bounds"]


def c_wind_direction(t):
    extra = '\n[fields]\norientation = { type = "wind", direction = "x" }\n'
    return ["impulses", plane(t, extra=extra), "-o", t / "o.npz"], ["s.toml", "fields.orientation.direction"]


def c_wind_strength(t):
    extra = '\n[fields]\norientation = { type = "wind", strength = nan }\n'
    return ["impulses", plane(t, extra=extra), "-o", t / "o.npz"], ["s.toml", "fields.orientation.strength"]


def c_kernel_scales_tiny(t):
    return ["impulses", plane(t, "[0.01, 0.01, 0.02]", "[1e-170, 1e-170, 1e-170]"), "-o", t / "o.npz"], \
        ["s.toml", "shell.kernel[0].scales", "1e-09"]


def c_mesh_divisions_float(t):
    return ["impulses", plane(t, "size = [1.0, 1.0]", "size = [1.0, 1.0]\ndivisions = 2.5"), "-o", t / "o.npz"], \
        ["s.toml", "mesh.divisions", "integer"]


def c_mesh_divisions_negative(t):
    return ["impulses", plane(t, "size = [1.0, 1.0]", "size = [1.0, 1.0]\ndivisions = -3"), "-o", t / "o.npz"], \
        ["s.toml", "mesh.divisions"]


def c_cell_size_huge(t):
    return ["impulses", plane(t, "cell_size = 0.1", "cell_size = 1e308"), "-o", t / "o.npz"], \
        ["s.toml", "shell.cell_size", "1e+09"]


def c_background_overflow(t):
    return ["impulses", plane(t, extra="\n[render]\nbackground = [1e308, 0, 0]\n"), "-o", t / "o.npz"], \
        ["s.toml", "render.background", "1e+06"]


def c_mass_overflow(t):
    return ["impulses", plane(t, "mass = 1e-4", "mass = 1e308"), "-o", t / "o.npz"], \
        ["s.toml", "shell.kernel[0].mass", "1e+06"]


def c_translate_overflow(t):
    return ["impulses", plane(t, "size = [1.0, 1.0]", "size = [1.0, 1.0]\ntranslate = [1e308, 0, 0]"),
            "-o", t / "o.npz"], ["s.toml", "mesh.translate", "1e+09"]


def c_height_overflow(t):
    return ["impulses", plane(t, "cell_size = 0.1", "cell_size = 0.1\nheight = [0, 1e308]"), "-o", t / "o.npz"], \
        ["s.toml", "shell.height", "1e+09"]


def c_cell_index_overflow(t):
    return ["impulses", plane(t, "size = [1.0, 1.0]", "size = [1.0, 1.0]\ntranslate = [9e8, 0, 0]"),
            "-o", t / "o.npz"], ["s.toml", "shell.cell_size", "2^30"]


def c_light_negative(t):
    return ["impulses", plane(t, extra="\n[[light]]\nirradiance = [-1, 1, 1]\n"), "-o", t / "o.npz"], \
        ["s.toml", "light[0].irradiance"]


def c_camera_origin_is_target(t):
    return ["impulses", plane(t, "origin = [0.0, 2.0, 2.0]", "origin = [0.0, 0.0, 0.0]"), "-o", t / "o.npz"], \
        ["s.toml", "camera"]


def c_binary_scene(t):
    (t / "s.toml").write_bytes(b"\xff\xd8\xff\xe0\x00\x10JFIF\x00")
    return ["impulses", t / "s.toml", "-o", t / "o.npz"], ["s.toml", "UTF-8"]


def c_utf16_scene(t):
    (t / "s.toml").write_bytes(PLANE.encode("utf-16"))
    return ["impulses", t / "s.toml", "-o", t / "o.npz"], ["s.toml", "UTF-16"]


def c_nested_arrays(t):
    (t / "s.toml").write_text("a = " + "[" * 10000 + "]" * 10000 + "\n")
    return ["impulses", t / "s.toml", "-o", t / "o.npz"], ["s.toml", "nested"]


def c_fifo_array(t):
    os.mkfifo(t / "f.npy")
    return ["impulses", plane(t, extra=grid_field("f.npy")), "-o", t / "o.npz"], \
        ["s.toml", "fields.density.file", "FIFO"]


def c_fifo_scene(t):
    os.mkfifo(t / "s.toml")
    return ["impulses", t / "s.toml", "-o", t / "o.npz"], ["s.toml", "FIFO"]


def c_absolute_path_outside(t):
    out = t.parent / f"{t.name}-elsewhere"
    out.mkdir(exist_ok=True)
    np.save(out / "d.npy", np.ones((2, 2, 2)))
    return ["impulses", plane(t, extra=grid_field(str(out / "d.npy"))), "-o", t / "o.npz"], \
        ["s.toml", "fields.density.file", "--allow-path"]


def c_dotdot_path(t):
    return ["impulses", plane(t, "shape = \"plane\"\nsize = [1.0, 1.0]", 'file = "../../../etc/passwd.obj"'),
            "-o", t / "o.npz"], ["s.toml", "mesh.file", "--allow-path"]


def c_symlink_out_of_folder(t):
    os.symlink("/etc/hostname", t / "d.npy")
    return ["impulses", plane(t, extra=grid_field("d.npy")), "-o", t / "o.npz"], \
        ["s.toml", "fields.density.file", "outside"]


def c_output_is_the_scene(t):
    s = plane(t)
    return ["impulses", s, "-o", s], ["s.toml", "input"]


def c_output_is_an_array_input(t):
    gaussians_npz(t / "g.npz")
    return ["impulses", scene(t, EXPLICIT), "-o", t / "g.npz"], ["g.npz", "input"]


def c_output_hard_link_to_input(t):
    s = plane(t)
    os.link(s, t / "link.npz")
    return ["impulses", s, "-o", t / "link.npz"], ["link.npz", "input"]


def c_reference_over_its_scene(t):
    s = plane(t)
    return ["reference", s, "-o", s, "--spp", "1", "--quiet"], ["s.toml", "input"]


def c_export_curves_over_its_scene(t):
    s = plane(t)
    return ["export", "curves", s, "-o", s], ["s.toml", "input"]


def c_sequence_spp_0(t):
    return ["render-sequence", plane(t), "--frames", "0:2", "--fps", "24", "-o",
            t / "f%04d.exr", "--spp", "0"], ["--spp"]


def c_output_fifo(t):
    os.mkfifo(t / "o.npz")
    return ["impulses", plane(t), "-o", t / "o.npz"], ["o.npz", "FIFO"]


def c_output_dev_null(t):
    return ["impulses", plane(t), "-o", "/dev/null"], ["/dev/null", "device"]


def c_variant_bogus(t):
    pytest.importorskip("mitsuba")
    return ["reference", plane(t), "-o", t / "o.exr", "--variant", "bogus", "--quiet"], ["--variant", "bogus"]


def c_variant_cuda(t):
    pytest.importorskip("mitsuba")
    import drjit as dr
    if dr.has_backend(dr.JitBackend.CUDA):
        pytest.skip("this machine has CUDA")
    return ["reference", plane(t), "-o", t / "o.exr", "--variant", "cuda_ad_rgb", "--quiet"], \
        ["--variant", "CUDA"]


def c_reference_spp_0(t):
    return ["reference", plane(t), "-o", t / "o.exr", "--spp", "0"], ["--spp"]


def c_resume_resolution_changed(t):
    pytest.importorskip("mitsuba")
    from mi_shellnoise import scene as S
    from mi_shellnoise.mitsuba.reference import header_of
    s = plane(t)
    sc = S.load(str(s))
    hdr = header_of(sc, "ea", 0, 16, sc.camera)
    imageio.write_exr(t / "o.exr", np.zeros((16, 16, 3), np.float32),
                      dict(hdr, spp=16, passes=1, seconds="1.0"))
    return ["reference", s, "-o", t / "o.exr", "--resume", "--resolution", "8", "8",
            "--method", "ea", "--spp", "32", "--quiet"], ["o.exr", "resolution", "16x16"]


def c_realtime_huge(t):
    return ["realtime", plane(t), "-o", t / "o.exr", "--resolution", "16384", "16384"], \
        ["--resolution", "16384x16384"]


@pytest.mark.parametrize("opt, value", [("--lowpass", "-1"), ("--lowpass", "nan"),
                                        ("--lowpass", "1e30"), ("--ns", "1000000")])
def test_realtime_knob_ranges(tmp_path, opt, value):
    assert not (f := refusal_faults(tmp_path, lambda t: (
        ["realtime", plane(t), "-o", t / "o.exr", "--method", "oit", opt, value], [opt]))), f


@pytest.mark.parametrize("opt, value", [("--t-stop", "nan"), ("--step", "-1"), ("--step", "1e-9")])
def test_raymarch_knob_ranges(tmp_path, opt, value):
    assert not (f := refusal_faults(tmp_path, lambda t: (
        ["realtime", plane(t), "-o", t / "o.exr", "--method", "raymarch", opt, value], [opt]))), f


def c_suite_entry_without_file(t):
    (t / "suite.toml").write_text('[suite]\nresolution = [8, 8]\n[[scene]]\nname = "x"\n')
    return ["validate", t / "suite.toml", "-o", t / "out", "--no-hardcases"], \
        ["suite.toml", "scene[0].file"]


def c_suite_view_origin_is_target(t):
    plane(t)
    (t / "suite.toml").write_text('[[scene]]\nfile = "s.toml"\n'
                                  'views = [{ origin = [1, 1, 1], target = [1, 1, 1] }]\n')
    return ["validate", t / "suite.toml", "-o", t / "out", "--no-hardcases"], \
        ["suite.toml", "scene[0].views[0]", "origin equals target"]


def c_allow_path_not_a_folder(t):
    return ["impulses", plane(t), "-o", t / "o.npz", "--allow-path", t / "nope"], ["--allow-path"]


IMPULSE = textwrap.dedent("""
    [[impulse]]
    position = [0, 0, 0]
    [[shell.kernel]]
    scales = [0.1, 0.1, 0.1]
    mass = 0.5
    [camera]
    origin = [0.0, 0.0, 1.0]
    resolution = [16, 16]
""")


def impulse(t, old, new):
    assert old in IMPULSE
    return scene(t, IMPULSE.replace(old, new))


# shapes and derived ranges: the key and the expected shape or range,
# never numpy's words; the range checks apply to what the fields make, not only the literals

def c_impulse_position_2(t):
    return ["impulses", impulse(t, "position = [0, 0, 0]", "position = [0, 0]"), "-o", t / "o.npz"], \
        ["s.toml", "impulse[0].position", "expected 3 numbers"]


def c_impulse_axes_ragged(t):
    return ["impulses", impulse(t, "position = [0, 0, 0]", "position = [0, 0, 0]\n"
                                "axes = [[1, 0, 0], [0, 1], [0, 0, 1]]"), "-o", t / "o.npz"], \
        ["s.toml", "impulse[0].axes", "3 column vectors of 3 numbers"]


def c_impulse_scale_2(t):
    return ["impulses", impulse(t, "position = [0, 0, 0]", "position = [0, 0, 0]\nscale = [1, 2]"),
            "-o", t / "o.npz"], ["s.toml", "impulse[0].scale", "a number or 3 numbers"]


def c_impulse_scale_times_kernel_tiny(t):
    # 1e-9 is in range alone, but makes the kernel's sigmas 1e-10
    return ["impulses", impulse(t, "position = [0, 0, 0]", "position = [0, 0, 0]\nscale = 1e-9"),
            "-o", t / "o.npz"], ["s.toml", "impulse[0].scale", "sigmas", "[1e-09, 1e+09]"]


def c_fields_scale_tiny_expression(t):
    return ["impulses", plane(t, extra='\n[fields]\nscale = "1e-300"\n'), "-o", t / "o.npz"], \
        ["s.toml", "fields.scale", "sigmas", "[1e-09, 1e+09]"]


def c_fields_scale_tiny_constant(t):
    return ["impulses", plane(t, extra="\n[fields]\nscale = 1e-300\n"), "-o", t / "o.npz"], \
        ["s.toml", "fields.scale", "sigmas"]


def c_fields_scale_mass_overflow(t):
    return ["impulses", plane(t, extra='\n[fields]\nscale = "1e7"\n', old="mass = 1e-4",
                              new="mass = 1e5"), "-o", t / "o.npz"], \
        ["s.toml", "fields.scale", "mass"]


def c_fields_colour_overflow(t):
    return ["impulses", plane(t, extra='\n[fields]\ncolour = "1e9"\n'), "-o", t / "o.npz"], \
        ["s.toml", "fields.colour", "1e+06"]


def c_mesh_scale_tiny(t):
    return ["impulses", plane(t, "size = [1.0, 1.0]", "size = [1.0, 1.0]\nscale = 1e-300"),
            "-o", t / "o.npz"], ["s.toml", "mesh.scale", "spans"]


def c_light_nan_irradiance(t):
    # the range stated is the one enforced: negative values are refused too
    return ["impulses", plane(t, extra="\n[[light]]\nirradiance = [nan, 1, 1]\n"), "-o", t / "o.npz"], \
        ["s.toml", "light[0].irradiance", "in [0, 1e+06]"]


# envmaps: the header checked before decoding, the values at load, one
# line naming environment.file, for both renderers

def envmap(t, pixels=None, claim=None, raw=None):
    """The PLANE scene under an envmap sky.exr: ``pixels`` (H, W, 3), or a small file whose
    header ``claim``s (W, H) pixels, or ``raw`` bytes."""
    p = t / "sky.exr"
    if raw is not None:
        p.write_bytes(raw)
    else:
        import OpenEXR
        img = np.ones((4, 8, 3), np.float32) if pixels is None else pixels
        with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                          {"RGB": np.asarray(img, np.float32)}) as f:
            f.write(str(p))
    if claim is not None:                     # a data window of claim pixels: 2 kB of file
        b = bytearray(p.read_bytes())
        for name in (b"dataWindow\0box2i\0", b"displayWindow\0box2i\0"):
            i = b.index(name) + len(name) + 4
            b[i:i + 16] = struct.pack("<iiii", 0, 0, claim[0] - 1, claim[1] - 1)
        p.write_bytes(bytes(b))
    return plane(t, extra='\n[environment]\nfile = "sky.exr"\n')


def c_envmap_header_claims_100000x50000_realtime(t):
    return ["realtime", envmap(t, claim=(100000, 50000)), "-o", t / "o.exr"], \
        ["s.toml", "environment.file", "100000x50000", "16384"]


def c_envmap_header_claims_100000x50000_reference(t):
    return ["reference", envmap(t, claim=(100000, 50000)), "-o", t / "o.exr", "--quiet"], \
        ["s.toml", "environment.file", "100000x50000"]


def c_envmap_over_the_budget(t):
    return ["realtime", envmap(t, claim=(16000, 8000)), "-o", t / "o.exr", "--max-memory", "1G"], \
        ["s.toml", "environment.file", "budget"]


def c_envmap_all_negative(t):
    return ["reference", envmap(t, -np.ones((4, 8, 3))), "-o", t / "o.exr", "--quiet"], \
        ["s.toml", "environment.file", "negative"]


def c_envmap_all_nan(t):
    return ["realtime", envmap(t, np.full((4, 8, 3), np.nan)), "-o", t / "o.exr"], \
        ["s.toml", "environment.file", "non-finite"]


def c_envmap_all_zero(t):
    return ["realtime", envmap(t, np.zeros((4, 8, 3))), "-o", t / "o.exr"], \
        ["s.toml", "environment.file", "every pixel is 0"]


def c_envmap_overflow_with_scale(t):
    s = envmap(t, np.full((4, 8, 3), 10.0))
    s.write_text(s.read_text() + "scale = 1e6\n")
    return ["reference", s, "-o", t / "o.exr", "--quiet"], ["s.toml", "environment.file", "1e+06"]


def c_envmap_not_an_exr(t):
    return ["reference", envmap(t, raw=b"v\x2f1\x01" + b"\0" * 2000), "-o", t / "o.exr", "--quiet"], \
        ["s.toml", "environment.file", "not a readable OpenEXR"]


CORPUS = {k[2:]: v for k, v in sorted(globals().items()) if k.startswith("c_")}


def refusal_faults(tmp_path, build) -> list[str]:
    """Run the command ``build(folder)`` makes; what is wrong with its refusal (empty: refused
    cleanly): exit 2, one line naming each of ``names``, no traceback, every file as it was,
    within the CPU and memory bounds."""
    work = tmp_path / "w"
    work.mkdir()
    argv, names = build(work)
    before = snapshot(tmp_path)
    rc, lines, cpu, peak = run_cli(argv)
    if rc != 2 or len(lines) != 1:
        return [f"exit {rc}, {len(lines)} lines: {lines}"]
    line = lines[0]
    faults = [f"{n!r} not named in {line!r}" for n in names if str(n) not in line]
    if "Traceback" in line or "internal error" in line:
        faults.append(f"not a user error: {line!r}")
    if snapshot(tmp_path) != before:
        faults.append("a file was changed, created or left behind")
    if not cpu < MAX_CPU_S:
        faults.append(f"{cpu:.2f} s of CPU")
    if not peak < MAX_PEAK_BYTES:
        faults.append(f"{peak / 2**20:.0f} MiB traced")
    return faults


@pytest.mark.parametrize("case", sorted(CORPUS))
def test_refused_cleanly(tmp_path, case):
    assert not (f := refusal_faults(tmp_path, CORPUS[case])), f


# --------------------------------------------------------------------------- what does work

def test_allow_path_lets_a_scene_read_another_folder(tmp_path):
    other = tmp_path / "shared"
    other.mkdir()
    np.save(other / "d.npy", np.ones((2, 2, 2)))
    work = tmp_path / "w"
    work.mkdir()
    s = plane(work, extra=grid_field(str(other / "d.npy")))
    assert run_cli(["impulses", s, "-o", work / "o.npz"])[0] == 2
    rc, lines, _, _ = run_cli(["impulses", s, "-o", work / "o.npz", "--allow-path", other])
    assert rc == 0, lines
    assert (work / "o.npz").is_file()


def test_a_kernel_colour_may_be_one_number(tmp_path):
    s = plane(tmp_path, "mass = 1e-4", "mass = 1e-4\ncolour = 0.5")
    rc, lines, _, _ = run_cli(["impulses", s, "-o", tmp_path / "o.npz"])
    assert rc == 0, lines
    assert np.allclose(np.load(tmp_path / "o.npz")["colours"], 0.5)


def test_obj_with_a_latin1_comment_reads_without_charset_detection(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "charset_normalizer", None)    # as if not installed
    (tmp_path / "m.obj").write_bytes("# caf\xe9 cr\xe8me\n".encode("latin-1") +
                                     b"v 0 0 0\nv 1 0 0\nv 0 0 1\nf 1 3 2\n")
    s = plane(tmp_path, 'shape = "plane"\nsize = [1.0, 1.0]', 'file = "m.obj"')
    rc, lines, _, _ = run_cli(["impulses", s, "-o", tmp_path / "o.npz"])
    assert rc == 0, lines


def test_outputs_get_the_umask_mode_and_keep_a_mode(tmp_path):
    old = os.umask(0o022)
    try:
        rc, lines, _, _ = run_cli(["impulses", plane(tmp_path), "-o", tmp_path / "o.npz"])
        assert rc == 0, lines
        assert stat.S_IMODE(os.stat(tmp_path / "o.npz").st_mode) == 0o644
        imageio.write_png(tmp_path / "i.png", np.zeros((2, 2, 3)))
        assert stat.S_IMODE(os.stat(tmp_path / "i.png").st_mode) == 0o644
        os.umask(0o077)
        files.write_text(tmp_path / "t.txt", "a")
        assert stat.S_IMODE(os.stat(tmp_path / "t.txt").st_mode) == 0o600
        os.chmod(tmp_path / "o.npz", 0o640)             # written over: keeps its mode
        run_cli(["impulses", tmp_path / "s.toml", "-o", tmp_path / "o.npz"])
        assert stat.S_IMODE(os.stat(tmp_path / "o.npz").st_mode) == 0o640
    finally:
        os.umask(old)
    assert not [f for f in os.listdir(tmp_path) if files.TMP_TAG in f]


# --------------------------------------------------------------------------- full disks

def _enospc(_f):
    raise OSError(28, "No space left on device")


def _exr_text(tmp):
    def write(_f):      # what OpenEXR raises: its own text, naming the file it writes
        raise RuntimeError(f'Failed to write pixel data to image file "{tmp}". No space left '
                           "on device.")
    return write


def test_a_full_disk_names_the_output_not_the_temporary_file(tmp_path, monkeypatch):
    out = tmp_path / "o.bin"
    with pytest.raises(files.FileError) as e:
        files.atomic_write(out, _enospc)
    assert str(e.value) == f"{out}: cannot write it: no space left on the device of {tmp_path}"
    tmp = files.temp_prefix(str(out)) + files._host() + f"-{os.getpid()}"
    with pytest.raises(files.FileError) as e:
        files.atomic_write(out, _exr_text(tmp))
    assert files.TMP_TAG not in str(e.value) and "no space left" in str(e.value)
    assert not os.listdir(tmp_path)
    real_open = os.open

    def refuse(p, *a, **k):              # a folder one may not write in (as a non-root user)
        if files.TMP_TAG in str(p):
            raise PermissionError(13, "Permission denied", p)
        return real_open(p, *a, **k)
    monkeypatch.setattr(files.os, "open", refuse)
    with pytest.raises(files.FileError, match=f"{out}: cannot write it: {tmp_path} is not "
                                              "writable"):
        files.atomic_write(out, b"x")
    monkeypatch.undo()
    with pytest.raises(ValueError, match="not an I/O error"):     # other errors pass through
        files.atomic_write(out, lambda f: (_ for _ in ()).throw(ValueError("not an I/O error")))
    assert not os.listdir(tmp_path)


@pytest.fixture
def tiny_tmpfs(tmp_path):
    """A 64 kB tmpfs (root only: skipped elsewhere)."""
    d = tmp_path / "tiny"
    d.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs",
                                            str(d)], capture_output=True).returncode:
        pytest.skip("mounting a tmpfs needs root")
    try:
        yield d
    finally:
        subprocess.run(["umount", str(d)], capture_output=True)


def test_disk_full_and_read_only_on_a_real_file_system(tiny_tmpfs, tmp_path):
    """A real ENOSPC and EROFS (a small tmpfs): exit 2, one line naming the output, nothing
    left behind, for the .npz writer and the EXR / PNG writers (OpenEXR's own error)."""
    s = plane(tmp_path, "size = [1.0, 1.0]", "size = [4.0, 4.0]")     # 3600 Gaussians
    out = tiny_tmpfs / "o.npz"
    filler = tmp_path / "filler"                   # the disk all but full: 8 kB left
    filler.write_bytes(b"\0" * (56 << 10))
    subprocess.run(["mv", str(filler), str(tiny_tmpfs)], check=True)
    rc, lines, _, _ = run_cli(["impulses", s, "-o", out])
    assert rc == 2 and lines == [f"error: {out}: cannot write it: no space left on the device "
                                 f"of {tiny_tmpfs}"], lines
    img = np.random.default_rng(0).random((256, 256, 3)).astype(np.float32)
    for name, write in (("a.exr", imageio.write_exr), ("a.png", imageio.write_png)):
        with pytest.raises(files.FileError, match=f"{tiny_tmpfs / name}: cannot write it: no "
                                                  "space left"):
            write(tiny_tmpfs / name, img)
    assert os.listdir(tiny_tmpfs) == ["filler"]
    subprocess.run(["mount", "-o", "remount,ro", str(tiny_tmpfs)], check=True)
    rc, lines, _, _ = run_cli(["impulses", s, "-o", out])
    assert rc == 2 and lines == [f"error: {out}: cannot write it: {tiny_tmpfs} is on a "
                                 "read-only file system"], lines


WRITER = textwrap.dedent("""
    import sys, time
    from mi_shellnoise import files
    with files.atomic_path(sys.argv[1]) as tmp:
        with open(tmp, "wb") as f:
            f.write(b"half of it")
            f.flush()
            print(tmp, flush=True)
            time.sleep(60)
            f.write(b"never")
""")


def test_no_temporary_file_after_kill_9_and_a_rerun(tmp_path):
    out = tmp_path / "o.bin"
    out.write_bytes(b"the old file")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [os.path.dirname(os.path.dirname(os.path.abspath(files.__file__)))] +
        [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    p = subprocess.Popen([sys.executable, "-c", WRITER, str(out)], stdout=subprocess.PIPE,
                         text=True, env=env)
    try:
        tmp = p.stdout.readline().strip()
        assert tmp and os.path.exists(tmp) and files.TMP_TAG in tmp
        files.clean_stale(str(out))                      # its writer is alive: left alone
        assert os.path.exists(tmp)
        p.kill()                                         # SIGKILL: no cleanup runs
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == -9
    assert os.path.exists(tmp) and out.read_bytes() == b"the old file"   # killed mid-write
    files.write_text(out, "the new file")                # a rerun of the same output
    assert out.read_text() == "the new file"
    assert sorted(os.listdir(tmp_path)) == ["o.bin"]     # the dead writer's file is gone


def test_image_bug_is_refused_before_writing(tmp_path):
    img = np.ones((4, 4, 3), np.float32)
    img[1, 2, 0] = np.nan
    with pytest.raises(imageio.ImageBug, match="bug: please report"):
        imageio.write_exr(tmp_path / "a.exr", img)
    img[1, 2, 0] = -0.5
    with pytest.raises(imageio.ImageBug, match="negative"):
        imageio.write_png(tmp_path / "a.png", img)
    assert not os.listdir(tmp_path)


def test_validate_fails_a_background_only_case_and_exits_non_zero(tmp_path):
    """A view that sees nothing is a failed case (never a perfect score); a run whose cases
    failed exits 1 naming them."""
    text = EXPLICIT.replace('[impulses]\nfile = "g.npz"\n', '[[impulse]]\nposition = [0, 0, 0]\n'
                            '[[shell.kernel]]\nscales = [0.1, 0.1, 0.1]\nmass = 0.5\n')
    scene(tmp_path, text)
    (tmp_path / "suite.toml").write_text(textwrap.dedent("""
        [suite]
        resolution = [4, 4]
        reference = "oracle"
        reference_spp = 2
        reference_max_spp = 2
        [[scene]]
        name = "away"
        file = "s.toml"
        views = [{ name = "away", origin = [0, 0, 1], target = [0, 0, 2] }]
    """))
    rc, lines, _, _ = run_cli(["validate", tmp_path / "suite.toml", "-o", tmp_path / "out",
                               "--no-hardcases", "--cache", tmp_path / "cache",
                               "--quiet"])
    assert rc == 1 and len(lines) == 1, lines
    assert "away/away" in lines[0] and "only the background" in lines[0]


def test_one_atomic_writer_for_the_project():
    """Every file the project writes goes through ``mi_shellnoise.files`` (temporary file +
    rename): no direct open-for-writing, write_text, np.save to a path, savefig, mkstemp or
    rename elsewhere (writes into a ``tmp`` path or an open file object are those of
    ``files.atomic_path``)."""
    import re
    root = os.path.dirname(os.path.dirname(os.path.abspath(files.__file__)))
    pats = [re.compile(p) for p in (
        r"open\((?!tmp\b)[^)]*['\"][wax]b?\+?['\"]", r"(?<!files)\.write_(text|bytes)\(",
        r"np\.save(z|z_compressed)?\((?!(f|fh|tmp)\b)", r"\.savefig\((?!tmp\b)",
        r"mkstemp|os\.replace\(|os\.rename\(")]
    bad = []
    for pkg in ("mi_shellnoise", "realtime", "validation"):
        for d, _, fs in os.walk(os.path.join(root, pkg)):
            for f in fs:
                p = os.path.join(d, f)
                if not f.endswith(".py") or p == os.path.abspath(files.__file__):
                    continue
                with open(p, encoding="utf-8") as fh:
                    for i, line in enumerate(fh):
                        code = line.split("#")[0]
                        if any(q.search(code) for q in pats):
                            bad.append(f"{os.path.relpath(p, root)}:{i + 1}: {line.strip()}")
    assert not bad, "\n".join(bad)
