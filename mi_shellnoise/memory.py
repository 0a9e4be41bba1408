"""What memory this process may still use, and the budget work must fit: one frozen budget per
command (``settings.Settings.max_memory``, ``--max-memory``), else ``FRACTION`` of the least
that any limit leaves (``process_limits``: MemAvailable, the address-space limit RLIMIT_AS,
the memory limit of the process's cgroups, v2 and v1, at every level); an explicit budget is
capped by the hard limits. Also what reading a file will cost, estimated from its size and
header before it is read (``check_need``, ``check_mesh_file``); ``ResourceError`` (one line
naming the estimate, the budget and how it was set) refuses work that cannot fit.

The shell's own estimates (cells, impulses, Gaussians) are ``mi_shellnoise.resources``.
"""
from __future__ import annotations

import math
import os

FRACTION = 0.5               # default budget: half of what the process may still use


class ResourceError(ValueError):
    """Work refused before it starts: the message names the estimate, the budget, the key."""


def parse_bytes(text) -> int:
    """'4G', '512M', '1.5e9', '800k' (binary units: k = 2^10, M = 2^20, G = 2^30, T = 2^40)."""
    s = str(text).strip()
    mult = {"k": 2 ** 10, "m": 2 ** 20, "g": 2 ** 30, "t": 2 ** 40}
    unit = s[-1:].lower()
    num = s[:-1] if unit in mult else s
    if s[-2:].lower() in ("kb", "mb", "gb", "tb"):
        unit, num = s[-2].lower(), s[:-2]
    try:
        v = float(num) * mult.get(unit, 1)
    except ValueError:
        raise ValueError(f"--max-memory: expected a size such as 4G or 512M, got {text!r}") \
            from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"--max-memory: expected a positive size, got {text!r}")
    return int(v)


def set_budget(value) -> None:
    """The budget of the current settings (bytes, or a string for ``parse_bytes``; None: the
    default): the Python API's ``--max-memory`` (``settings.update``)."""
    from . import settings as settings_mod
    settings_mod.update(max_memory=None if value is None else (
        parse_bytes(value) if isinstance(value, str) else int(value)))


# --------------------------------------------------------------------------- process limits

CGROUP_ROOT = "/sys/fs/cgroup"      # where the cgroup file systems are mounted
LIMIT_NAMES = {"available": "available (MemAvailable)",
               "address space": "left under the address-space limit (ulimit -v)",
               "cgroup": "left under the cgroup's memory limit"}


def process_limits() -> list[tuple[int, str]]:
    """(bytes this process may still allocate, which limit) for every limit that applies:
    the memory available (MemAvailable), the address-space limit (RLIMIT_AS less what the
    process has mapped: VmSize) and the memory limit of its cgroup, at every level up to the
    root (v2 ``memory.max`` less ``memory.current``; v1 ``memory.limit_in_bytes`` less
    ``memory.usage_in_bytes``)."""
    out = [(available(), "available")]
    as_left = address_space_left()
    if as_left is not None:
        out.append((as_left, "address space"))
    cg = cgroup_left()
    if cg is not None:
        out.append((cg, "cgroup"))
    return out


def available() -> int:
    """Memory available to new allocations (Linux MemAvailable; else the physical memory)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 8 * 2 ** 30


def address_space_left() -> int | None:
    """RLIMIT_AS (soft) less the process's mapped size; None without a limit."""
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, OSError, ValueError):
        return None
    if soft == resource.RLIM_INFINITY or soft < 0:
        return None
    return max(int(soft) - _status_bytes("VmSize"), 0)


def _status_bytes(key: str) -> int:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


def cgroup_left(root: str | None = None, proc_cgroup: str = "/proc/self/cgroup") -> int | None:
    """The least that a memory limit of this process's cgroups leaves (every level from its
    own cgroup up, v2 and v1); None without a limit."""
    root = root or CGROUP_ROOT
    try:
        with open(proc_cgroup) as f:
            lines = f.read().splitlines()
    except OSError:
        return None
    left = []
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        _, ctrl, path = parts
        if ctrl == "":                                   # v2: the unified hierarchy
            base, files_ = (root, ("memory.max", "memory.current"))
            if not os.path.exists(os.path.join(root, "cgroup.controllers")):
                base = os.path.join(root, "unified")
        elif "memory" in ctrl.split(","):                # v1: the memory controller
            base, files_ = (os.path.join(root, "memory"),
                            ("memory.limit_in_bytes", "memory.usage_in_bytes"))
        else:
            continue
        for d in _cgroup_levels(base, path):
            lim, used = (_read_int(os.path.join(d, f)) for f in files_)
            if lim is not None and lim < 2 ** 60:         # "max" / 2^63 - 4096: no limit
                left.append(max(lim - (used or 0), 0))
    return min(left) if left else None


def _cgroup_levels(base: str, path: str) -> list[str]:
    """The folders of a cgroup and of its ancestors under ``base`` (a container that sees only
    its own cgroup at ``base``: that one)."""
    parts = [p for p in path.strip("/").split("/") if p and p != ".."]
    out = [os.path.join(base, *parts[:i]) for i in range(len(parts), -1, -1)]
    return [d for d in out if os.path.isdir(d)]


def _read_int(path: str) -> int | None:
    try:
        with open(path) as f:
            text = f.read().strip()
    except OSError:
        return None
    if text == "max":
        return None
    try:
        return int(text)
    except ValueError:
        return None


def budget(settings=None) -> tuple[int, str]:
    """(bytes, how it was set) of ``settings`` (default: the current settings): their
    ``max_memory`` (``--max-memory``), capped by what the process's hard limits leave; else
    ``FRACTION`` of the least that any limit leaves (``process_limits``)."""
    from . import settings as settings_mod
    s = settings or settings_mod.current()
    lims = process_limits()
    if s.max_memory is not None:
        hard = [(n, how) for n, how in lims if how != "available"]
        n, how = min(hard, default=(None, ""))
        if n is not None and n < s.max_memory:
            return n, f"--max-memory {fmt(s.max_memory)}, capped by the {fmt(n)} {LIMIT_NAMES[how]}"
        return s.max_memory, "--max-memory"
    n, how = min(lims)
    return int(FRACTION * n), (f"{FRACTION:.0%} of the {fmt(n)} {LIMIT_NAMES[how]}; "
                               "--max-memory to change")


def fmt(n) -> str:
    n = float(n)
    for unit, v in (("TB", 2 ** 40), ("GB", 2 ** 30), ("MB", 2 ** 20), ("kB", 2 ** 10)):
        if n >= v:
            return f"{n / v:.3g} {unit}"
    return f"{n:.0f} B"


def _at(where):
    return f"{where}: " if where else ""


# --------------------------------------------------------------------------- file costs
# What reading a file will cost, from its size and header, before it is read (measured on
# this code: tests/test_resources.py). A text mesh costs its bytes a few times over (the bytes,
# their decoding, the parser's strings) plus each vertex and face line's arrays; a binary mesh
# a multiple of its bytes; an array its bytes (read in place) plus its float64 copy.

TEXT_MESH_BYTE_COST = 3.5        # a text mesh's bytes: read, decoded, split by the parser
TEXT_MESH_LINE_BYTES = 220       # a vertex or face line: the parser's arrays, the cleaning
MIN_LINE = 8                     # the shortest vertex / face line ("f 1 2 3\n")
BINARY_MESH_BYTE_COST = 20       # a binary mesh (STL: 50 bytes a face; PLY, GLB...) per byte


def check_need(need: float, what: str, where: str = "", settings=None) -> None:
    """Refuse reading a file that needs ``need`` bytes (``what``: the file and the estimate's
    reason) when that is over the budget of ``settings``."""
    b, how = budget(settings)
    if need > b:
        raise ResourceError(f"{_at(where)}{what}: reading it needs about {fmt(need)}, over the "
                            f"memory budget of {fmt(b)} ({how})")


def text_mesh_cost(path: str, size: int, budget_bytes: float) -> float:
    """Bytes to read a text mesh of ``size`` bytes: its bytes a few times over plus every
    vertex and face line's arrays (lines counted only where the bound of ``size / MIN_LINE``
    lines could exceed ``budget_bytes``; the count streams the file in chunks)."""
    bound = TEXT_MESH_BYTE_COST * size + TEXT_MESH_LINE_BYTES * size / MIN_LINE
    if bound <= budget_bytes:
        return bound
    lines = 0
    with open(path, "rb") as f:
        tail = b"\n"
        for chunk in iter(lambda: f.read(1 << 24), b""):
            buf = tail + chunk
            lines += buf.count(b"\nv") + buf.count(b"\nf")
            tail = buf[-1:]
    return TEXT_MESH_BYTE_COST * size + TEXT_MESH_LINE_BYTES * lines


def check_mesh_file(path: str, size: int, text: bool, where: str = "", settings=None) -> None:
    """Refuse reading a mesh file that would not fit the budget (``where``: its name)."""
    b, _ = budget(settings)
    need = text_mesh_cost(path, size, b) if text else BINARY_MESH_BYTE_COST * size
    check_need(need, f"a {'text' if text else 'binary'} mesh of {fmt(size)}", where, settings)
