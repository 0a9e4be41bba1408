"""``shellnoise realtime SCENE -o out.exr --method M``: one frame, headless (EGL).

Writes linear float32 RGBA EXR (``.exr``) or sRGB PNG (``.png``; ``--png`` adds one next to an
EXR) and prints the frame's timings (GPU query and wall time per pass), kernel count,
fragments shaded and GPU memory. Impulses are generated on the GPU unless
``--numpy-impulses`` (upload the numpy model's Gaussians instead: the fallback path).
"""
from __future__ import annotations

import json
import os

from .renderer import FOOTPRINTS, METHOD_KNOBS, METHODS, RANGES  # noqa: F401 (RANGES: the CLI's checks)

APPLIES = METHOD_KNOBS
KNOBS = tuple(sorted(set().union(*METHOD_KNOBS.values())))

MAX_PIXELS = 4096 * 4096     # a frame's render targets: about 64 bytes a pixel


def check_knobs(knobs: dict) -> None:
    """Every knob finite and in its range (one line naming the option)."""
    import math

    from mi_shellnoise.scene import SceneError
    for k, v in knobs.items():
        if k not in RANGES:
            continue
        lo, hi, integer = RANGES[k]
        if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
            raise SceneError(f"--{k.replace('_', '-')}: expected {'an integer' if integer else 'a number'} "
                             f"in [{lo:g}, {hi:g}], got {v}")


def check_resolution(resolution, key: str) -> None:
    """A frame the render targets can hold on this OpenGL device."""
    from mi_shellnoise.scene import SceneError
    from . import context
    w, h = (int(v) for v in resolution)
    if w * h > MAX_PIXELS:            # refused before any OpenGL is started
        side = 16384
    else:
        info = context.create().info
        side = min(int(info.get("GL_MAX_TEXTURE_SIZE", 16384)),
                   int(info.get("GL_MAX_RENDERBUFFER_SIZE", 16384)))
    if not (1 <= w <= side and 1 <= h <= side and w * h <= MAX_PIXELS):
        raise SceneError(f"{key}: {w}x{h}: expected each side in [1, {side}] (this OpenGL "
                         f"device) and at most {MAX_PIXELS} pixels (4096x4096: the render "
                         "targets of a frame take about 64 bytes a pixel)")


def measured_defaults() -> str:
    """One line per method: the knobs it starts from (realtime/defaults.json)."""
    from . import defaults
    rows = [f"{m}: " + (", ".join(f"{k}={v}" for k, v in defaults.knobs(m).items()) or "-")
            for m in METHODS]
    return ("knobs not given take the measured defaults (realtime/defaults.json, the knee of "
            "each method's error-vs-time front; `shellnoise validate --write-defaults`): "
            + "; ".join(rows))



def configure(p):
    p.epilog = measured_defaults()
    p.add_argument("scene", help="scene TOML file, or a packaged scene's name (shellnoise "
                   "scenes)")
    p.add_argument("-o", "--output", required=True, help="output image (.exr linear, .png sRGB)")
    p.add_argument("--method", choices=METHODS, default="hybrid",
                   help="realtime method (default hybrid): instancing (opaque shapes), oit "
                   "(weighted blended EWA splats), hybrid (closest kernel + oit), sorted "
                   "(back-to-front EWA splats), raymarch (the candidate grid, exact per step)")
    p.add_argument("--ns", type=int, help="samples per kernel ray, Eq. 10 (0: analytic)")
    p.add_argument("--weight", type=int, choices=(0, 7, 8, 9, 10),
                   help="OIT depth weight: 0 constant, 7-10 McGuire-Bavoil 2013 Eq. 7-10")
    p.add_argument("--depth-unit", type=float, dest="depth_unit",
                   help="world length of the weight functions' depth unit (default 1)")
    p.add_argument("--lowpass", type=float,
                   help="pixel-filter variance override, px^2 (default: the pixel box's 1/12; "
                        "0: pixel-centre samples)")
    p.add_argument("--footprint", choices=FOOTPRINTS,
                   help="pixel footprint of every method but instancing: box (default: the "
                        "pixel box, each kernel's opacity integral kept), gauss (its Gaussian "
                        "approximation) or depth (the optical depth filtered, classic EWA)")
    p.add_argument("--supersample", type=int, metavar="N",
                   help="render N x N sub-pixels per pixel, box-downsampled (default 1)")
    p.add_argument("--msaa", type=int, choices=(0, 4),
                   help="sorted: 4 = sub-pixel coverage masks on 4x MSAA samples (default 0)")
    p.add_argument("--alpha-cut", type=float, dest="alpha_cut",
                   help="hybrid: opacity above which a kernel can be the closest (default 1e-3)")
    p.add_argument("--radius", type=float,
                   help="instancing: opaque shape radius in sigmas (default: each Gaussian's "
                        "shape of the same coverage)")
    p.add_argument("--step", type=float, help="raymarch: bin length along the ray, world units "
                   "(default h/16: each bin's optical depth is exact, the step sets how finely "
                   "kernels are ordered)")
    p.add_argument("--step-rel", type=float, dest="step_rel",
                   help="raymarch: step as a fraction of the cell size h (default 1/16)")
    p.add_argument("--t-stop", type=float, dest="t_stop",
                   help="raymarch: stop below this transmittance (default 1e-4)")
    p.add_argument("--sort", choices=("auto", "cpu", "gpu"),
                   help="sorted: where to sort (default auto: CPU on llvmpipe, else GPU)")
    p.add_argument("--resolution", type=int, nargs=2, metavar=("W", "H"),
                   help="image width and height in pixels (default: the scene's camera.resolution)")
    p.add_argument("--numpy-impulses", action="store_true",
                   help="generate impulses with numpy and upload them (fallback path)")
    p.add_argument("--unlit", action="store_true",
                   help="ignore the scene's lights, environment and surfaces (the noise alone)")
    p.add_argument("--shadow-layers", type=int, dest="shadow_layers", default=16,
                   help="opacity shadow map layers per light: 4, 8, 12 or 16 (default 16)")
    p.add_argument("--shadow-size", type=int, dest="shadow_size", default=None,
                   help="shadow map texels per side (default: twice the larger image side, 128 to 1024)")
    p.add_argument("--env-shadows", type=int, dest="env_shadows", default=None,
                   help="environment occlusion from N shadowed directions, 0 to 8 (default 6 "
                        "where the scene has an environment; 0: the environment unshadowed)")
    p.add_argument("--no-shadows", action="store_true", dest="no_shadows",
                   help="lit, but without shadow maps")
    p.add_argument("--single-scattering", action="store_true", dest="single_scattering",
                   help="lit, single scattering only (default: multiple scattering between "
                        "strands and blades by the dual scattering approximation)")
    p.add_argument("--png", action="store_true", help="also write a PNG next to an EXR")
    p.add_argument("--json", action="store_true", help="print the frame's stats as JSON")


def run(args) -> int:
    from mi_shellnoise import scene as scene_mod
    from mi_shellnoise.imageio import image_format, write_image, write_png
    from .renderer import Renderer
    ext = "." + image_format(args.output, "--output")
    import moderngl

    from mi_shellnoise import files, guests
    sc = scene_mod.load(args.scene)
    guests.refuse(sc, "the realtime renderer")
    png = os.path.splitext(args.output)[0] + ".png" if ext == ".exr" and args.png else None
    files.check_outputs([args.output, png], sc.input_files())
    knobs = {k: getattr(args, k) for k in KNOBS if getattr(args, k) is not None}
    ignored = sorted(set(knobs) - APPLIES[args.method])
    if ignored:
        raise scene_mod.SceneError(f"--method {args.method} takes no "
                                   + ", ".join("--" + k.replace("_", "-") for k in ignored))
    check_knobs(knobs)
    if args.shadow_layers not in (4, 8, 12, 16):
        raise scene_mod.SceneError(f"--shadow-layers: expected 4, 8, 12 or 16, got "
                                   f"{args.shadow_layers}")
    if args.shadow_size is not None and not 16 <= args.shadow_size <= 4096:
        raise scene_mod.SceneError(f"--shadow-size: expected texels per side in [16, 4096], "
                                   f"got {args.shadow_size}")
    ss = int(knobs.get("supersample", 1))       # the frame rendered is ss x ss larger
    if args.resolution:
        check_resolution([r * ss for r in args.resolution], "--resolution" +
                         (f" x --supersample {ss}" if ss > 1 else ""))
        sc = sc.with_camera(resolution=tuple(args.resolution))
    else:
        check_resolution([r * ss for r in sc.camera.resolution], f"{sc.path}: camera.resolution"
                         + (f" x --supersample {ss}" if ss > 1 else ""))
    noise = sc.noise()
    src = noise.gaussians() if args.numpy_impulses else noise
    try:
        r = Renderer(src, sc.camera, sc.background)
        if not args.unlit:
            r.set_shot(sc, layers=args.shadow_layers, size=args.shadow_size,
                       shadows=not args.no_shadows, env_shadows=args.env_shadows,
                       multiple=not args.single_scattering)
        img = r.render(args.method, **knobs)
    except ValueError as e:
        msg = str(e)
        for k in knobs:               # a knob's own error names the option it came from
            if msg.startswith((k + " ", k + ":")):
                msg = f"--{k.replace('_', '-')}: {msg}"
                break
        raise scene_mod.SceneError(msg) from None
    except moderngl.Error as e:
        w, h = sc.camera.resolution
        raise scene_mod.SceneError(f"--method {args.method} at {w}x{h}: OpenGL refused the frame "
                                   f"({' '.join(str(e).split())}); expected a smaller "
                                   "--resolution or scene") from None
    st = r.last_stats
    hdr = {"method": args.method, "knobs": json.dumps(knobs), "scene": sc.path,
           "scene_hash": sc.content_hash(), "kernels": st["kernels"]}
    write_image(args.output, img, hdr)
    if png:
        write_png(png, img)
    if args.json:
        print(json.dumps(st, default=str))
    else:
        print(format_stats(st, getattr(r, "generate_ms", None)))
    return 0


def format_stats(st, generate_ms=None) -> str:
    w, h = st["resolution"]
    lines = [f"{st['method']}: {w}x{h}, {st['kernels']} kernels ({st['gaussians']} Gaussians), "
             f"{st['fragments']} fragments, {st['wall_ms']:.1f} ms wall"]
    if generate_ms is not None:
        lines.append(f"  GPU impulse generation: {generate_ms:.1f} ms")
    for name, p in st["passes"].items():
        q = "      n/a" if p["gpu_ms"] is None else f"{p['gpu_ms']:9.2f}"
        lines.append(f"  {name:16s} {p['wall_ms']:9.2f} ms wall  {q} ms GPU query"
                     + (f"  {p['fragments']} fragments" if "fragments" in p else "")
                     + (f"  {p['passes']} passes, step {p['step']:.4g}"
                        + (f", {p['rays_cut']} rays cut by the driver and resumed"
                           if p.get("rays_cut") else "") if "passes" in p else ""))
    mem = st["memory"]
    lines.append("  GPU memory: " + ", ".join(f"{k} {v / 2**20:.2f} MiB" for k, v in mem.items())
                 + f" (total {sum(mem.values()) / 2**20:.2f} MiB)")
    return "\n".join(lines)
