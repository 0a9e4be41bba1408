"""Mitsuba variants: the plugins run on llvm_ad_rgb (and cuda_ad_rgb, not testable here); every
other variant is refused in one line naming those, from Python and from the command line.
And Mitsuba's own integrators warn, once per render, that they drop a shellnoise object."""
import subprocess
import sys

import pytest

from mi_shellnoise.scene import example_scene

from test_bad_input import refusal_faults

EXPLICIT = example_scene("explicit")


def python(code):
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    return r.returncode, r.stdout, r.stderr


@pytest.mark.parametrize("variant", ["scalar_rgb", "llvm_ad_spectral", "llvm_ad_mono"])
def test_import_under_an_unsupported_variant_is_one_line(variant):
    rc, out, err = python(
        "import mitsuba as mi\n"
        f"mi.set_variant({variant!r})\n"
        "try:\n    import mi_shellnoise.mitsuba\n"
        "except Exception as e:\n    print(type(e).__name__); print(str(e))\n")
    assert rc == 0, err
    kind, msg = out.strip().split("\n")         # exactly one line of message
    assert kind == "VariantError" and repr(variant) in msg
    assert "llvm_ad_rgb" in msg and "cuda_ad_rgb" in msg and "scalar" not in msg.replace(
        repr(variant), "")


def test_switch_to_an_unsupported_variant_refuses_the_plugins_and_back_works():
    rc, out, err = python(
        "import mitsuba as mi\nimport mi_shellnoise.mitsuba\n"
        "mi.set_variant('llvm_ad_spectral')\n"
        "try:\n    mi.load_dict({'type': 'shellnoise_ea'})\n"
        "except RuntimeError as e:\n    print('REFUSED', str(e).splitlines()[-1])\n"
        "mi.set_variant('llvm_ad_rgb')\n"           # registered by the variant callback
        "print('LOADED', mi.load_dict({'type': 'shellnoise_ea'}))\n")
    assert rc == 0, err
    refused = next(ln for ln in out.splitlines() if ln.startswith("REFUSED"))
    assert "VariantError" in refused and "'llvm_ad_spectral' is not supported" in refused
    assert "LOADED ShellNoiseEA" in out


def c_variant_scalar(t):
    return ["reference", EXPLICIT, "-o", t / "x.exr", "--variant", "scalar_rgb"], \
        ["--variant", "'scalar_rgb'", "expected llvm_ad_rgb"]


def c_variant_spectral(t):
    return ["reference", EXPLICIT, "-o", t / "x.exr", "--variant", "llvm_ad_spectral"], \
        ["--variant", "expected llvm_ad_rgb"]


def c_variant_mistyped(t):
    return ["reference", EXPLICIT, "-o", t / "x.exr", "--variant", "llvm_adrgb"], \
        ["--variant", "not a variant of this Mitsuba build", "expected llvm_ad_rgb"]


def c_variant_cuda_without_device(t):
    return ["reference", EXPLICIT, "-o", t / "x.exr", "--variant", "cuda_ad_rgb"], \
        ["--variant", "needs a CUDA device"]


def c_sequence_variant_mono(t):
    return ["render-sequence", EXPLICIT, "-o", t / "f%02d.exr", "--variant", "llvm_ad_mono"], \
        ["--variant", "expected llvm_ad_rgb"]


CORPUS = {k[2:]: v for k, v in sorted(globals().items()) if k.startswith("c_")}


@pytest.mark.parametrize("case", sorted(CORPUS))
def test_cli_variant_refused_in_one_line(tmp_path, case):
    import drjit as dr
    if case == "variant_cuda_without_device" and dr.has_backend(dr.JitBackend.CUDA):
        pytest.skip("this machine has a CUDA device")
    assert not (f := refusal_faults(tmp_path, CORPUS[case])), f


def test_message_lists_only_variants_that_work():
    from mi_shellnoise.mitsuba.reference import check_variant
    with pytest.raises(ValueError) as e:
        check_variant("nope")
    listed = str(e.value).split("expected", 1)[1]
    assert "llvm_ad_rgb" in listed
    for bad in ("scalar", "spectral", "mono", "polarized"):
        assert bad not in listed


# --------------------------------------------------------------------------- the warning

@pytest.fixture(scope="module")
def mi():
    import mitsuba
    mitsuba.set_variant("llvm_ad_rgb")
    import mi_shellnoise.mitsuba
    mi_shellnoise.mitsuba.register()
    return mitsuba


def scene(mi, integrator, noise=True, interior=False):
    from mi_shellnoise.mitsuba.render import medium_box
    d = {"type": "scene", "integrator": {"type": integrator},
         "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}},
         "sky": {"type": "constant"}}
    if noise:
        fur = {"type": "shellnoise", "filename": EXPLICIT}
        if interior:
            med = mi.load_dict(fur)
            d["box"] = medium_box(med, med.bbox_lo, med.bbox_hi)
        else:
            d["fur"] = fur
    return mi.load_dict(d)


def warnings_of(capfd):
    out = capfd.readouterr()
    return [ln for ln in (out.out + out.err).splitlines() if "ignores the shellnoise" in ln]


@pytest.mark.parametrize("integrator", ["path", "volpath", "prb", "direct"])
def test_mitsuba_integrators_warn_once_per_render(mi, capfd, integrator):
    sc = scene(mi, integrator)
    capfd.readouterr()
    mi.render(sc, spp=1)
    w = warnings_of(capfd)
    assert len(w) == 1 and "'shellnoise_path'" in w[0] and "fur" in w[0], w
    sc.integrator().render(sc, sc.sensors()[0], spp=1)        # not through mi.render
    mi.render(sc, spp=1)
    assert len(warnings_of(capfd)) == 2


def test_no_warning_where_nothing_is_dropped(mi, capfd):
    capfd.readouterr()
    mi.render(scene(mi, "shellnoise_path"), spp=1)
    mi.render(scene(mi, "path", noise=False), spp=1)
    mi.render(scene(mi, "volpath", interior=True), spp=1)      # volpath traces an interior
    assert warnings_of(capfd) == []
