"""Find a libLLVM that Dr.Jit's LLVM backend can use, before that backend starts.

Dr.Jit 1.5 emits ``llvm.minimum``; LLVM 15 (Debian 12's default) cannot lower it on x86 and
kills the process on the first ``dr.minimum``. LLVM 16 or newer
works. This module points ``DRJIT_LIBLLVM_PATH`` at the newest suitable library unless the
user already set it, and :func:`require` raises a clear error (not an abort) where none exists.
Dr.Jit reads the variable lazily, when the LLVM backend first initializes, so setting it
after ``import drjit`` but before the first ``llvm_*`` array works.
"""
from __future__ import annotations

import glob
import os
import re

MIN_VERSION = 16
INSTALL_HINT = ("install LLVM 16 or newer, e.g. on Debian 12 `apt-get install libllvm19`, "
                "or set DRJIT_LIBLLVM_PATH to such a libLLVM.so")
_DIRS = ["/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib", "/usr/lib64",
         "/usr/local/lib", "/opt/homebrew/opt/llvm/lib", "/usr/local/opt/llvm/lib"]


def _version(path: str) -> int:
    m = re.search(r"LLVM[-.]?(\d+)", os.path.basename(path))
    if m:
        return int(m.group(1))
    m = re.search(r"llvm-(\d+)", path)
    return int(m.group(1)) if m else -1


def candidates() -> list[str]:
    """libLLVM files of version >= MIN_VERSION, newest first."""
    found = set()
    for d in _DIRS:
        for pat in ("libLLVM*.so*", "libLLVM*.dylib"):
            found.update(glob.glob(os.path.join(d, pat)))
        found.update(glob.glob(f"/usr/lib/llvm-*/lib/libLLVM*.so*"))
    good = [p for p in found if _version(p) >= MIN_VERSION and os.path.isfile(p)]
    return sorted(good, key=lambda p: (-_version(p), len(p)))


def configure() -> str | None:
    """Set DRJIT_LIBLLVM_PATH to a suitable libLLVM unless set; return the path in use."""
    cur = os.environ.get("DRJIT_LIBLLVM_PATH")
    if cur:
        return cur
    c = candidates()
    if c:
        os.environ["DRJIT_LIBLLVM_PATH"] = c[0]
        return c[0]
    return None


def require() -> str:
    """Like :func:`configure`, but raise RuntimeError naming what to install if none is found."""
    path = configure()
    if path is None:
        raise RuntimeError("Dr.Jit's LLVM backend needs libLLVM >= %d and none was found; %s"
                           % (MIN_VERSION, INSTALL_HINT))
    v = _version(path)
    if 0 <= v < MIN_VERSION:
        raise RuntimeError(f"DRJIT_LIBLLVM_PATH={path} is LLVM {v}, which aborts the process on "
                           f"dr.minimum; {INSTALL_HINT}")
    return path
