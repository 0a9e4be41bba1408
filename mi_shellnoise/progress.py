"""Progress of long builds (cells, impulses) on stderr: a ``tqdm`` bar that appears only once
the work has run ``DELAY`` seconds, only on a terminal (``SHELLNOISE_PROGRESS=1`` shows it
anywhere, ``=0`` nowhere), and that leaves no line behind when the work ends.

The model's long loops take a ``progress`` argument of this shape (``bar``): a function
``(description, total) -> context manager`` whose value ``update(n)`` advances the bar by n,
so that the numpy model stays free of any display.
"""
from __future__ import annotations

import contextlib
import os
import sys

DELAY = 2.0          # seconds of work before a bar appears


def enabled(stream=None) -> bool:
    """Whether bars are shown on ``stream`` (default stderr)."""
    flag = os.environ.get("SHELLNOISE_PROGRESS", "")
    if flag in ("0", "1"):
        return flag == "1"
    stream = stream or sys.stderr
    return bool(getattr(stream, "isatty", lambda: False)())


@contextlib.contextmanager
def bar(desc: str, total: float, unit: str = "", stream=None, delay: float | None = None):
    """A context manager yielding ``update(n)`` for ``total`` units of work ``desc`` (shown
    after ``delay`` seconds, default ``DELAY``)."""
    stream = stream or sys.stderr
    if not enabled(stream):
        yield lambda n=1: None
        return
    from tqdm import tqdm
    t = tqdm(total=total, desc=desc, unit=unit, file=stream,
             delay=DELAY if delay is None else delay, leave=False,
             unit_scale=True, dynamic_ncols=True)
    try:
        yield t.update
    finally:
        t.close()
