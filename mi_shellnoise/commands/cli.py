"""The shellnoise command: one subcommand per job, each defined in the module that owns it.

Each subcommand module exposes ``configure(parser)`` (adds its arguments) and ``run(args)``
(returns an exit status); modules are imported only when their subcommand runs, so that
``shellnoise --help`` and ``shellnoise demo`` stay fast and need neither Mitsuba nor OpenGL.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from .. import resources
from .. import settings as settings_mod

ALLOW_HELP = ("let the scene read files under DIR too (a scene reads files under its own "
              "folder and the packaged assets only); repeatable")


def _leaves(p):
    """The parser itself, or the parsers of its own subcommands (``bench realtime``)."""
    if p._subparsers is None:
        return [p]
    out = []
    for a in p._subparsers._group_actions:
        for q in getattr(a, "choices", {}).values():
            out += _leaves(q)
    return out or [p]


# name -> (module, one-line help)
SUBCOMMANDS = {
    "demo": ("mi_shellnoise.commands.demo", "run the main job on the embedded default scene"),
    "impulses": ("mi_shellnoise.commands.impulses", "write a scene's generated Gaussians to .npz"),
    "export": ("mi_shellnoise.commands.export", "export curves: strands as Mitsuba curve files"),
    "reference": ("mi_shellnoise.commands.reference",
                  "converged Mitsuba reference render (.exr linear or .png sRGB)"),
    "render-sequence": ("mi_shellnoise.commands.sequence",
                        "an animation: one reference per frame of scene time, with previews"),
    "realtime": ("realtime.cli", "render one frame with a realtime method (headless)"),
    "bench": ("mi_shellnoise.commands.bench", "print timings and errors: bench model | realtime | "
              "reference | production | roulette | walk | farm | pixel"),
    "validate": ("validation.cli", "error against references versus time, with a report"),
    "view": ("mi_shellnoise.viewer", "interactive authoring viewer"),
    "scenes": ("mi_shellnoise.commands.scenes", "list the packaged example scenes, which every "
               "command also takes by name (shellnoise reference grass -o grass.exr)"),
}


# the subcommands that build shells: they take --max-memory (mi_shellnoise.resources)
BUILDS_SHELLS = ("demo", "impulses", "export", "reference", "render-sequence", "realtime",
                 "validate", "view")


DESCRIPTION = ("shellnoise: procedural fur, grass and lichen as volumetric shell spot noise "
               "(Pavie et al. 2016): scene files to Gaussians, exact Mitsuba references, "
               "realtime OpenGL renders, validation")
EPILOG = ("SCENE arguments take a scene file or the name of a packaged scene (shellnoise "
          "scenes lists them). Errors are one line (exit 2); SHELLNOISE_DEBUG=1 shows the "
          "traceback. 'shellnoise COMMAND --help' describes each command.")


def build_parser(argv=None) -> argparse.ArgumentParser:
    """The parser of ``argv`` (default ``sys.argv[1:]``): a subcommand's own options are
    configured only when ``argv`` names it or asks for help (its module is imported then)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(prog="shellnoise", description=DESCRIPTION, epilog=EPILOG)
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (mod, help_) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(_module=mod)
        if name in BUILDS_SHELLS:
            resources.add_option(p)
        if "--help" in argv or "-h" in argv or (argv and argv[0] == name):
            try:
                importlib.import_module(mod).configure(p)
            except ModuleNotFoundError as e:
                from .. import extras
                if extras.extra_of(e) is None and (not e.name or not mod.startswith(e.name)):
                    raise
                p.set_defaults(_missing=extras.missing(f"shellnoise {name}", e))
            for q in _leaves(p):
                q.add_argument("--allow-path", action="append", default=[], metavar="DIR",
                               dest="allow_path", help=ALLOW_HELP)
    return ap


def command_settings(args) -> settings_mod.Settings:
    """The settings of the command's options (``--allow-path``, ``--max-memory``)."""
    mem = getattr(args, "max_memory", None)
    return settings_mod.Settings().allowing(getattr(args, "allow_path", None) or []) \
        .with_budget(None if mem is None else resources.parse_bytes(mem))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    args = build_parser(argv).parse_args(argv)
    if getattr(args, "_missing", None):
        print(f"error: {args._missing}", file=sys.stderr)
        return 2
    from .. import catalog
    debug = debug_enabled()
    try:
        if isinstance(getattr(args, "scene", None), str):     # a packaged scene by name
            args.scene = catalog.resolve(args.scene)
        args.settings = command_settings(args)
        with settings_mod.use(args.settings):      # the loaders' and farm tasks' settings
            return int(importlib.import_module(args._module).run(args) or 0)
    except (ValueError, RuntimeError, OSError) as e:
        # bad input (SceneError, model errors, a missing libLLVM): one clear line, exit 2;
        # SHELLNOISE_DEBUG=1 shows the traceback
        if debug:
            raise
        print(f"error: {_one_line(e)}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as e:
        # a module of an extra (moderngl, imgui...): one line naming the extra, exit 2
        from .. import extras
        if debug:
            raise
        if extras.extra_of(e) is None:
            return _internal_error(e)
        print(f"error: {extras.missing(f'shellnoise {args.command}', e)}", file=sys.stderr)
        return 2
    except MemoryError as e:
        if debug:
            raise
        print(f"error: out of memory ({_one_line(e) or 'MemoryError'}); the job needs more "
              "memory than this machine has", file=sys.stderr)
        return 2
    except Exception as e:       # noqa: BLE001 - never a traceback for the user: a bug line
        if debug:
            raise
        return _internal_error(e)


def _internal_error(e) -> int:
    print(f"error: internal error {type(e).__name__}: {_one_line(e)} (a bug: please "
          "report it; SHELLNOISE_DEBUG=1 shows the traceback)", file=sys.stderr)
    return 1


def debug_enabled() -> bool:
    """SHELLNOISE_DEBUG=1 (or true, yes): show tracebacks instead of one-line errors; unset,
    empty, 0 or anything else: off."""
    return os.environ.get("SHELLNOISE_DEBUG", "").strip().lower() in ("1", "true", "yes")


def _one_line(e) -> str:
    return " ".join(str(e).split())


if __name__ == "__main__":
    sys.exit(main())
