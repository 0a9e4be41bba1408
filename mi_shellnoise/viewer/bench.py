"""Frame time in the viewer against the headless renderer, same scene, view and method.

    xvfb-run -a python -m mi_shellnoise.viewer.bench SCENE [--method oit] [--frames 15]

prints medians over ``--frames`` of (a) ``Renderer.render`` in a headless process (EGL),
(b) whole viewer frames (render + upload + images + ImGui + swap) in the window, interleaved
frame by frame with (b') the bare ``Renderer.render`` call on the window's context, and (c) the
headless process again (after the window: the machine's drift), with the ratios b / b' (the
viewer's overhead, measured side by side) and b / mean(a, c). The viewer renders every frame.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np


def headless(scene: str, method: str, frames: int, knobs: dict) -> dict:
    import mi_shellnoise  # noqa: F401
    from mi_shellnoise import scene as scene_mod
    from realtime import Renderer, context
    sc = scene_mod.load(scene)
    ctx = context.create()
    r = Renderer(sc.noise(), sc.camera, sc.background, ctx=ctx)
    r.render(method, **knobs)                    # warm-up: shader compilation
    ms = []
    for _ in range(frames):
        t0 = time.perf_counter()
        r.render(method, **knobs)
        ms.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": float(np.median(ms)), "kernels": r.n_kernels,
            "device": context.device_name(ctx)}


def window(scene: str, method: str, frames: int, size=(1100, 700)) -> dict:
    import mi_shellnoise  # noqa: F401
    from .app import App, Viewer, make_window
    wnd = make_window(size)
    v = Viewer(scene, wnd, method)
    app = App(v)
    v.continuous = True
    t = time.perf_counter()
    bare, parts = [], []
    try:
        for i in range(frames + 2):              # 2 warm-up frames (compilation, atlas)
            # interleaved: the bare renderer call on the same context, then a viewer frame
            t0 = time.perf_counter()
            v.live.render(v.method, v.camera(), **v.knobs_for())
            bare.append((time.perf_counter() - t0) * 1e3)
            now = time.perf_counter()
            app.frame(now - t)
            parts.append(dict(v.timing))
            t = now
            if i == 1:
                parts.clear()
                v.frame_ms.clear()
                v.render_ms.clear()
                bare.clear()
        v.frame_ms = list(v.frame_ms)[-frames:]
        st = v.frame_stats()
        st["bare_ms"] = float(np.median(bare))
        st["parts"] = {k: float(np.median([p[k] for p in parts])) for k in parts[0]}
        st["device"] = wnd.ctx.info["GL_RENDERER"]
        st["knobs"] = v.knobs_for()
    finally:
        app.ui.shutdown()
        wnd.destroy()
    return st


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--method", default="oit")
    ap.add_argument("--frames", type=int, default=15)
    ap.add_argument("--headless-json", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.headless_json:
        print(json.dumps(headless(a.scene, a.method, a.frames, json.loads(a.headless_json))))
        return 0
    from .app import Viewer  # noqa: F401  (fail early without the viewer's extras)
    from realtime.renderer import METHOD_KNOBS
    knobs = {k: x for k, x in {"ns": 0, "weight": 7}.items() if k in METHOD_KNOBS[a.method]}

    def run_headless():
        out = subprocess.run([sys.executable, "-m", "mi_shellnoise.viewer.bench", a.scene,
                              "--method", a.method, "--frames", str(a.frames),
                              "--headless-json", json.dumps(knobs)],
                             capture_output=True, text=True, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    h1 = run_headless()
    w = window(a.scene, a.method, a.frames)
    h2 = run_headless()
    base = (h1["median_ms"] + h2["median_ms"]) / 2
    print(f"scene {a.scene}, method {a.method} {knobs}, {w['kernels']} kernels, "
          f"{w['resolution'][0]}x{w['resolution'][1]}, median of {a.frames} frames")
    print(f"headless (EGL, {h1['device']}):  {h1['median_ms']:.1f} ms, after: "
          f"{h2['median_ms']:.1f} ms")
    print(f"viewer frame (GLX under the window, {w['device']}): {w['frame_ms']:.1f} ms "
          f"(its render {w['render_ms']:.1f} ms)")
    print("viewer frame parts (median ms): " + ", ".join(f"{k} {x:.1f}" for k, x in
                                                          w["parts"].items()))
    print(f"same process and context, interleaved: Renderer.render {w['bare_ms']:.1f} ms")
    print(f"ratio viewer frame / Renderer.render (interleaved): {w['frame_ms'] / w['bare_ms']:.3f}")
    print(f"ratio viewer frame / headless process: {w['frame_ms'] / base:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
