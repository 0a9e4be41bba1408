"""``shellnoise reference SCENE -o out.exr``: the command line of the Mitsuba reference
(``mi_shellnoise.mitsuba.reference`` holds the renderer and the pass loop; its docstring
says how passes, seeds and ``--resume`` work)."""
from __future__ import annotations

import os
import sys
import time

from ..mitsuba.reference import (GENERATIONS, REFERENCE_METHODS, MethodError, Reference,
                                 check_resume_format, choose_method, header_of, resume_state,
                                 run_passes)


def configure(p):
    p.add_argument("scene", help="scene TOML file, or a packaged scene's name (shellnoise "
                   "scenes)")
    p.add_argument("-o", "--output", required=True,
                   help="output image: .exr (OpenEXR, linear float, resumable) or .png (8-bit "
                   "sRGB); the running mean is written after every pass")
    p.add_argument("--spp", type=int, default=None, help="total samples per pixel "
                   "(default: the scene's render.spp, else 256)")
    p.add_argument("--pass-spp", type=int, default=16, help="samples per progressive pass")
    p.add_argument("--seed", type=int, default=None, help="base seed (default: render.seed or 0)")
    p.add_argument("--method", choices=REFERENCE_METHODS, default="auto",
                   help="auto: path when the scene has lights or an environment, else ea; a "
                   "method that cannot honour the scene stops (exit 2)")
    p.add_argument("--noise-only", action="store_true",
                   help="the noise alone: no body, objects, environment or lights")
    p.add_argument("--resume", action="store_true",
                   help="continue the render in OUTPUT (an .exr written by this command with "
                   "the same settings)")
    p.add_argument("--resolution", type=int, nargs=2, metavar=("W", "H"), default=None,
                   help="image width and height in pixels (default: the scene's camera.resolution)")
    p.add_argument("--variant", default="llvm_ad_rgb",
                   help="Mitsuba variant: llvm_ad_rgb (default, CPU) or cuda_ad_rgb (needs a "
                   "CUDA device)")
    p.add_argument("--png", default=None, metavar="FILE.png",
                   help="also write a PNG for viewing (8-bit sRGB) when the render ends")
    p.add_argument("--generation", choices=GENERATIONS, default="render",
                   help="render: the noise generated region by region as rays reach it, into "
                   "a pool within the memory budget (--max-memory); upfront: every Gaussian "
                   "expanded first (the images differ by noise only)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    from .. import farm
    farm.add_arguments(p, "passes")


MAX_SPP = 1 << 24
MAX_SIDE = 16384


def check_options(args) -> None:
    """Numbers of the command line in their ranges and output names whose suffix names a
    format (one line naming the option)."""
    from .. import imageio
    from ..scene import SceneError
    imageio.image_format(args.output, "--output")
    if args.png:
        imageio.image_format(args.png, "--png", ("png",))
    if args.resume:
        check_resume_format(args.output)
    from ..mitsuba.reference import check_variant
    check_variant(args.variant)
    for opt, v, lo, hi in (("--spp", args.spp, 1, MAX_SPP), ("--pass-spp", args.pass_spp, 1,
                                                                MAX_SPP),
                           ("--seed", args.seed, 0, 2 ** 32 - 1)):
        if v is not None and not lo <= v <= hi:
            raise SceneError(f"{opt}: expected an integer in [{lo}, {hi}], got {v}")
    if args.resolution and not all(1 <= r <= MAX_SIDE for r in args.resolution):
        raise SceneError(f"--resolution: expected W H in [1, {MAX_SIDE}], got "
                         f"{' '.join(map(str, args.resolution))}")


def suffix(args) -> str:
    """What the header's method adds for the options that change the image's numbers."""
    return (("/noise-only" if getattr(args, "noise_only", False) else "")
            + ("/upfront" if getattr(args, "generation", "render") == "upfront" else ""))


def run(args) -> int:
    from .. import files, scene as scene_mod
    sc = scene_mod.load(args.scene)
    files.check_outputs([args.output, args.png], sc.input_files())   # over an input: named
    check_options(args)                                              # before the suffix
    if args.resolution:
        sc = sc.with_camera(resolution=tuple(args.resolution))
    spp = int(args.spp if args.spp is not None else sc.render.get("spp", 256))
    seed = int(args.seed if args.seed is not None else sc.render.get("seed", 0))
    if args.resume and os.path.exists(args.output):      # a mismatch is refused before setup
        method = choose_method(sc, args.method, args.noise_only)
        resume_state(args.output, header_of(sc, method + suffix(args), seed, args.pass_spp,
                                            sc.camera))
    if args.farm is not None:
        return run_farm(args, sc, spp, seed)
    t = time.perf_counter()
    from ..memory import ResourceError
    from ..scene import SceneError
    from ..mitsuba import FlatKernelError
    try:
        r = Reference(sc, args.method, args.variant, noise_only=args.noise_only,
                      generation=args.generation)
    except FlatKernelError as e:
        print(f"error: {args.scene}: --method medium: {e}", file=sys.stderr)
        return 2
    except MethodError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (ResourceError, SceneError) as e:      # a shell too big to expand up front
        if args.generation != "upfront" or "GB to build" not in str(e):
            raise
        print(f"error: {e}; or generate it as rays reach it: --generation render (the "
              "default)", file=sys.stderr)
        return 2
    kernel = f" (kernel {r.kernel})" if r.kernel != r.method else ""
    print(f"{args.scene}: method {r.method}{kernel}", file=sys.stderr)
    prep = time.perf_counter() - t
    hdr = header_of(sc, r.method + suffix(args), seed, args.pass_spp, r.camera)
    res = run_passes(r, args.output, spp, args.pass_spp, seed, hdr, args.resume, args.quiet,
                     png=args.png)
    per = res["seconds"] / max(res["spp"], 1)
    what = f"{len(r.gaussians)} Gaussians" if r.gaussians is not None else \
        "noise generated at render time"
    print(f"{args.output}: {res['spp']} spp, method {r.method}{kernel}, {what}, "
          f"setup {prep:.2f} s, {per * 1e3:.1f} ms/spp")
    log = r.generation_log()
    if log:
        print(f"{args.output}: {log}")
    return 0


def run_farm(args, sc, spp: int, seed: int) -> int:
    """The passes as tasks on a Ray cluster (``mi_shellnoise.mitsuba.reference_farm``)."""
    from .. import farm
    from ..mitsuba.reference import choose_method
    from ..mitsuba.reference_farm import run_farm_passes
    farm.ray_module()                      # the one-line error before any work without Ray
    noise_only = bool(getattr(args, "noise_only", False))
    method = choose_method(sc, args.method, noise_only)
    # the header of the one-process command, so that either can --resume the other
    hdr = header_of(sc, method + suffix(args), seed, args.pass_spp, sc.camera)
    t = time.perf_counter()
    with farm.session(args.farm, args.farm_workers, args.task_cpus,
                      getattr(args, "settings", None)) as f:
        res = run_farm_passes(f, sc, method, args.variant, args.output, spp, args.pass_spp,
                              seed, hdr, args.resume, args.quiet, png=args.png,
                              noise_only=noise_only, generation=args.generation)
        summary = f.summary()
    wall = time.perf_counter() - t
    print(f"{args.output}: {res['spp']} spp in {res['passes']} passes, method {method}: "
          f"{res['rendered']} rendered, {res['reused_passes']} kept from before; "
          f"{res['builds']} tracer builds; {wall:.2f} s wall, "
          f"{res['seconds'] / max(res['spp'], 1) * 1e3:.1f} ms/spp of pass time")
    print(summary)
    return 0
