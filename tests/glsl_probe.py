"""Run shaders/depth_probe.comp on a batch of inputs (the GLSL functions' pins use it)."""
import numpy as np

from realtime import context


def probe(ctx, mode, args, records=None, rc=3.0, n=None, lowpass=0.0, setup=None):
    """Output rows (n, 4) float64 of probe ``mode`` on ``args`` (float32 rows of 4); ``records``
    the Gaussian buffer (binding 0), ``setup(cs)`` binds anything else (tables)."""
    cs = context.compute(ctx, "depth_probe.comp")
    n = len(args) if n is None else n
    gbuf = ctx.buffer(np.zeros(20, np.float32).tobytes() if records is None else records.tobytes())
    inp = ctx.buffer(np.ascontiguousarray(args, np.float32).tobytes())
    out = ctx.buffer(reserve=16 * n)
    gbuf.bind_to_storage_buffer(0)
    inp.bind_to_storage_buffer(1)
    out.bind_to_storage_buffer(2)
    if setup is not None:
        setup(cs)
    # the viewport must be set even without a filter: the filter divides by it
    context.set_uniforms(cs, {"mode": mode, "n_items": n, "rc": float(rc), "lowpass": lowpass,
                              "viewport": (64.0, 64.0), "cam_tan": 0.5, "cam_f": (0.0, 0.0, -1.0)})
    cs.run(n)
    return np.frombuffer(out.read(), np.float32).reshape(n, 4).astype(np.float64)
