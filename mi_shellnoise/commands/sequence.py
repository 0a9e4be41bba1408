"""``shellnoise render-sequence SCENE --frames A:B --fps F -o frames/%04d.exr [--farm]``: an
animation, one converged reference per frame of the scene's time ``t``.

Frame i is rendered at ``t = t0 + i / fps`` (``t0``: the scene's ``render.time``, else 0):
the ``t`` of its formulas and of its wind field. Each frame is exactly what ``shellnoise
reference`` renders of the scene with ``render.time = t`` (same spp, pass_spp, seed, method:
the same header, so ``reference --resume`` can continue a frame). Frames are tasks
(``--farm``: Ray tasks; the scene's files must be at the same path on every node); the driver
writes each frame atomically as it arrives, and a rerun skips the frames already written
with the same settings. Then a contact sheet (``contact_sheet.png``) and a looping GIF
(``preview.gif``) are written next to the frames.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

from .. import farm as farm_mod


def configure(p):
    p.add_argument("scene", help="scene TOML file, or a packaged scene's name (shellnoise "
                   "scenes)")
    p.add_argument("-o", "--output", required=True,
                   help="frame pattern with a frame number, e.g. frames/%%04d.exr (linear "
                   "OpenEXR) or frames/%%04d.png (8-bit sRGB)")
    p.add_argument("--frames", default="0:24", help="START:STOP[:STEP], STOP excluded "
                   "(default 0:24)")
    p.add_argument("--fps", type=float, default=24.0, help="frames per second of scene time")
    p.add_argument("--spp", type=int, default=None, help="samples per pixel of each frame "
                   "(default: the scene's render.spp, else 64)")
    p.add_argument("--pass-spp", type=int, default=16, help="samples per progressive pass")
    p.add_argument("--seed", type=int, default=None, help="base seed (default: render.seed or 0)")
    p.add_argument("--method", default="auto", help="reference method (see shellnoise "
                   "reference --help)")
    p.add_argument("--resolution", type=int, nargs=2, metavar=("W", "H"), default=None,
                   help="image width and height in pixels (default: the scene's camera.resolution)")
    p.add_argument("--variant", default="llvm_ad_rgb",
                   help="Mitsuba variant: llvm_ad_rgb (default, CPU) or cuda_ad_rgb (needs a "
                   "CUDA device)")
    p.add_argument("--contact", default=None, help="contact sheet PNG (default: "
                   "contact_sheet.png beside the frames)")
    p.add_argument("--preview", default=None, help="animated GIF (default: preview.gif beside "
                   "the frames)")
    p.add_argument("--no-preview", action="store_true", help="write neither preview")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    farm_mod.add_arguments(p, "frames")


def parse_frames(spec: str) -> range:
    try:
        parts = [int(v) for v in str(spec).split(":")]
        if len(parts) == 1:
            parts = [parts[0], parts[0] + 1]
        r = range(*parts)
    except (ValueError, TypeError):
        raise ValueError(f"--frames: expected START:STOP[:STEP] (integers, STOP excluded), got "
                         f"{spec!r}") from None
    if len(r) == 0:
        raise ValueError(f"--frames: {spec!r} holds no frame (STOP is excluded)")
    return r


def frame_path(pattern: str, i: int) -> str:
    try:
        a, b = pattern % 0, pattern % 1
    except (TypeError, ValueError):
        a = b = None
    if a is None or a == b:
        raise ValueError(f"-o: expected a pattern with one frame number such as "
                         f"frames/%04d.exr, got {pattern!r}")
    return pattern % i


def render_frame(scene_h, i: int, t: float, method: str, variant: str, threads: int,
                 spp: int, pass_spp: int, seed: int) -> dict:
    """Task: frame i, the reference of the scene at time t (its passes one after the other,
    merged as ``reference.run_passes`` merges them)."""
    from ..mitsuba import set_threads
    set_threads(threads)
    from ..mitsuba.reference import Reference, merge_pass, pass_image, plan_passes
    sc = farm_mod.get(scene_h).with_time(t)
    t0 = time.perf_counter()
    r = Reference(sc, method, variant)
    setup = time.perf_counter() - t0
    mean, done, seconds = None, 0, 0.0
    plan = plan_passes(spp, pass_spp)
    for k, n in plan:
        img, dt = pass_image(r, k, n, seed, f"frame {i} ")
        seconds += dt
        mean = merge_pass(mean, done, img, n)
        done += n
    return {"i": i, "t": t, "image": mean, "spp": done, "passes": len(plan),
            "seconds": seconds, "setup_s": setup, "gaussians": r.gaussian_count,
            "worker": farm_mod.worker_id()}


def frame_header(sc, method, seed, pass_spp, spp, i, t) -> dict:
    from ..mitsuba.reference import header_of
    return dict(header_of(sc.with_time(t), method, seed, pass_spp, sc.camera), frame=str(i),
                time=repr(float(t)), spp=str(spp), passes=str(-(-spp // pass_spp)))


def finished(path: str, want: dict) -> bool:
    """A frame already written with these settings (header equal on every key of ``want``:
    EXR attributes or PNG text chunks)."""
    from .. import imageio
    if not os.path.exists(path):
        return False
    try:
        hdr = imageio.read_header(path)
    except Exception:
        return False
    return all(hdr.get(k) == v for k, v in want.items())


def run(args) -> int:
    from tqdm import tqdm
    from .. import imageio, preview
    from .. import scene as scene_mod
    from ..mitsuba.reference import REFERENCE_METHODS, check_variant, choose_method
    frames = parse_frames(args.frames)
    if not (args.fps > 0 and np.isfinite(args.fps)):
        raise ValueError(f"--fps: expected a positive number, got {args.fps}")
    if args.method not in REFERENCE_METHODS:
        raise ValueError(f"--method: expected one of {', '.join(REFERENCE_METHODS)}, got {args.method!r}")
    check_variant(args.variant)
    paths = {i: frame_path(args.output, i) for i in frames}
    imageio.image_format(paths[frames[0]], "--output")
    if args.contact:
        imageio.image_format(args.contact, "--contact", ("png",))
    if args.preview:
        imageio.image_format(args.preview, "--preview", ("gif",))
    sc = scene_mod.load(args.scene)
    from .. import files
    files.check_outputs(list(paths.values()), sc.input_files())
    if args.resolution:
        sc = sc.with_camera(resolution=tuple(args.resolution))
    spp = int(args.spp if args.spp is not None else sc.render.get("spp", 64))
    seed = int(args.seed if args.seed is not None else sc.render.get("seed", 0))
    if spp < 1 or args.pass_spp < 1:
        raise scene_mod.SceneError("--spp and --pass-spp must be >= 1")
    t0 = float(sc.render.get("time", 0.0) or 0.0)
    times = {i: t0 + i / args.fps for i in frames}
    method = choose_method(sc, args.method)
    want = {i: frame_header(sc, method, seed, args.pass_spp, spp, i, times[i]) for i in frames}
    todo = [i for i in frames if not finished(paths[i], want[i])]
    if args.farm is not None:
        farm_mod.ray_module()            # the one-line error before any work without Ray
    wall = time.perf_counter()
    bare = sc.with_time(t0)              # no cached noise: each frame builds its own
    if bare.path != "<memory>":          # workers may run in another folder
        bare.path = os.path.abspath(bare.path)
    with farm_mod.maybe_session(args) as f:
        bar = tqdm(total=len(frames), initial=len(frames) - len(todo), unit="frame",
                   disable=args.quiet, file=sys.stderr, desc=os.path.basename(args.scene))
        try:
            if todo:
                scene_h = f.put(bare)
                work = [(scene_h, i, times[i], method, args.variant, f.threads, spp,
                         args.pass_spp, seed) for i in todo]
                for _, res in f.map(render_frame, work):
                    i = res["i"]
                    imageio.write_image(paths[i], res["image"],
                                        dict(want[i], seconds=f"{res['seconds']:.3f}"))
                    bar.update(1)
        except farm_mod.FarmError as e:
            msg = str(e)
            raise farm_mod.FarmError(msg if msg.startswith(args.scene) else
                                     f"{args.scene}: {msg}") from None
        finally:
            bar.close()
        summary = f.summary()
    wall = time.perf_counter() - wall
    written = []
    if not args.no_preview:
        base = os.path.dirname(os.path.abspath(paths[frames[0]]))
        imgs = [imageio.read_image(paths[i])[0] for i in frames]
        contact = args.contact or os.path.join(base, "contact_sheet.png")
        gif = args.preview or os.path.join(base, "preview.gif")
        preview.contact_sheet(contact, imgs, [f"{i}  t={times[i]:.2f}" for i in frames])
        preview.animation(gif, imgs, args.fps)
        written = [contact, gif]
    print(f"{len(frames)} frames ({len(todo)} rendered, {len(frames) - len(todo)} already "
          f"done), {spp} spp each, method {method}, {wall:.1f} s"
          + (f"; previews {', '.join(written)}" if written else ""))
    print(summary)
    return 0
