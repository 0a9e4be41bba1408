"""``shellnoise export curves SCENE -o fur.txt``: the noise's strands as Mitsuba curves.

Each elongated Gaussian is a strand segment along its long axis; the Gaussians of one
impulse are chained into one curve (``mi_shellnoise/curves.py`` states the rule, the radius
and the length). The file is Mitsuba 3's curve text format, one control point
``x y z radius`` per line and a blank line between curves, for a ``bsplinecurve`` (default)
or ``linearcurve`` shape in world space:

    <shape type="bsplinecurve"><string name="filename" value="fur.txt"/>
        <bsdf type="hair"><float name="eumelanin" value="1.3"/></bsdf></shape>

``mitsuba/curve_baseline.py`` builds the whole Mitsuba scene around such a file (the scene's
surfaces, lights, camera and the ``hair`` BSDF of its [material]).
"""
from __future__ import annotations

import time

from .. import curves as curves_mod
from ..scene import load


def configure(p):
    sub = p.add_subparsers(dest="what", metavar="WHAT")
    sub.required = True
    c = sub.add_parser("curves", help="strands as a Mitsuba bsplinecurve / linearcurve file",
                       description="strands as a Mitsuba bsplinecurve / linearcurve file")
    c.add_argument("scene", help="scene TOML file")
    c.add_argument("-o", "--output", required=True, help="output curve file (text)")
    c.add_argument("--kind", choices=curves_mod.KINDS, default="bspline",
                   help="bspline (Mitsuba bsplinecurve, default) or linear (linearcurve)")
    c.add_argument("--length-sigmas", type=float, default=2.0,
                   help="a segment spans mean +- L s_long along the long axis (default 2)")
    c.add_argument("--radius-scale", type=float, default=1.0,
                   help="radius = this * the cross-section's geometric-mean scale (default 1)")


def export_curves(sc, path, kind="bspline", length_sigmas=2.0, radius_scale=1.0) -> dict:
    """Write the scene's strands to ``path``; return counts, sizes and timings."""
    t0 = time.perf_counter()
    sn = sc.noise()
    gs = sn.gaussians()
    t1 = time.perf_counter()
    cv = curves_mod.strands(gs, length_sigmas, radius_scale)
    if len(cv) == 0:
        raise ValueError(f"{sc.path}: no Gaussians, so no strands to export")
    info = curves_mod.write(path, cv, kind)
    t2 = time.perf_counter()
    info.update(gaussians=len(gs), definition_bytes=sn.definition_bytes(),
                generate_seconds=t1 - t0, write_seconds=t2 - t1)
    return info


def run(args):
    if args.length_sigmas <= 0 or args.radius_scale <= 0:
        raise ValueError("export curves: --length-sigmas and --radius-scale must be positive")
    sc = load(args.scene)
    from .. import files
    files.check_outputs([args.output], sc.input_files())
    st = export_curves(sc, args.output, args.kind, args.length_sigmas, args.radius_scale)
    print(f"{args.output}: {st['curves']} curves ({st['kind']}), {st['control_points']} "
          f"control points, {st['segments']} segments from {st['gaussians']} Gaussians")
    print(f"size: {st['bytes'] / 1e6:.3g} MB of text ({16 * st['control_points'] / 1e6:.3g} MB "
          f"as float32 control points) versus the procedural definition "
          f"{st['definition_bytes'] / 1e6:.3g} MB")
    print(f"time: noise {st['generate_seconds']:.2f} s, strands + file "
          f"{st['write_seconds']:.2f} s")
    return 0
