"""``shellnoise view SCENE``: the interactive authoring viewer (docs/VIEWER.md).

Modules: ``edits`` (the document: every UI action, undo/redo, atomic comment-keeping save),
``paint`` (brushes writing per-vertex fields), ``camera`` (orbit/fly), ``live`` (the scene's
noise and realtime renderer kept in step with the document), ``background`` (the Mitsuba
reference in a subprocess), ``app`` (window and UI: moderngl-window + Dear ImGui).
"""
from __future__ import annotations


def configure(parser):
    parser.add_argument("scene", help="scene file (TOML) to open")
    parser.add_argument("--method", default="oit", choices=("instancing", "oit", "hybrid", "sorted",
                                                             "raymarch"),
                        help="realtime method to start with (realtime.METHODS)")
    parser.add_argument("--size", type=int, nargs=2, default=(1280, 800), metavar=("W", "H"),
                        help="window size")
    parser.add_argument("--script", help="run a Python script of viewer actions, then quit "
                        "(tests; see docs/VIEWER.md)")
    parser.add_argument("--screenshots", default=None,
                        help="folder for F12 screenshots (default: screenshots/ beside the scene)")
    parser.add_argument("--frames", type=int, default=0,
                        help="quit after this many frames (0: run until closed)")


def run(args) -> int:
    import sys
    try:
        from .app import main
        import moderngl_window  # noqa: F401
        import imgui_bundle  # noqa: F401
    except ImportError as e:
        from .. import extras
        print(f"error: {extras.missing('shellnoise view', e)}", file=sys.stderr)
        return 2
    try:
        return main(args)
    except Exception as e:  # noqa: BLE001 - no display is a user error, not a traceback
        if type(e).__name__ in ("NoSuchDisplayException", "NoSuchConfigException"):
            print(f"shellnoise view: cannot open a window ({e}); without a screen run it "
                  "under Xvfb: xvfb-run -a shellnoise view SCENE", file=sys.stderr)
            return 2
        raise
