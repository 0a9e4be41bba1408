"""``shellnoise scenes``: the packaged example scenes, each with its one-line description; any
command that takes a scene file also takes one of these names (``mi_shellnoise.catalog``)."""
from __future__ import annotations

from .. import catalog


def configure(p):
    p.add_argument("--paths", action="store_true",
                   help="print each scene's file path instead of its description")


def run(args) -> int:
    found = catalog.packaged()
    width = max(len(n) for n in found)
    if not args.paths:
        print("packaged scenes (give the name where a command takes a scene file, e.g. "
              "shellnoise reference grass -o grass.exr):")
    for name, path in found.items():
        print(f"  {name:<{width}}  {path if args.paths else catalog.description(path)}")
    return 0
