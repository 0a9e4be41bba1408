"""Ray plumbing of ``--farm``: a session on a local or remote Ray cluster and a map of one
function over many independent work items (reference passes, animation frames, validation
cases) that yields results as they finish.

- ``--farm`` alone: ``ray.init()``, which joins a cluster started on this machine with
  ``ray start --head`` or else starts a local one with every core; ``--farm ADDRESS`` joins
  that cluster (``HOST:PORT`` of its head); ``--farm-workers N`` starts a local one of N CPUs.
- Workers are separate processes: every task runs with the driver's ``PYTHONPATH`` prepended
  (a worktree or source checkout is found on nodes sharing the file system; elsewhere the
  installed package is used), and a task that touches Mitsuba imports ``mi_shellnoise.mitsuba``
  first in the worker, which points Dr.Jit at that machine's libLLVM.
- Faults: a task whose worker process or node is lost is retried by Ray (``MAX_RETRIES``); a
  task that raises (a bad scene, a bug) is not retried: the map cancels the rest and raises
  ``FarmError`` with the task's one-line error.
- ``farm.worker_cache``: one object per worker process and key (the Mitsuba tracer of a
  reference), so that a worker builds it once, not once per task.

Ray is an optional dependency (``pip install shellnoise[farm]``); importing this module does not
import it.
"""
from __future__ import annotations

import contextlib
import os
import platform
import sys
import time

MISSING = "--farm needs Ray: pip install shellnoise[farm]"
MAX_RETRIES = 3              # lost worker or node: retried this many times, then the run stops


class FarmError(RuntimeError):
    """A farm run that cannot go on (Ray missing, a task that failed): one line for the user."""


def ray_module():
    try:
        import ray
    except ImportError:
        raise FarmError(MISSING) from None
    return ray


def add_arguments(p, what: str = "work items") -> None:
    """The ``--farm`` options every farm-capable subcommand shares."""
    p.add_argument("--farm", nargs="?", const="", default=None, metavar="ADDRESS",
                   help=f"spread the {what} over a Ray cluster: ADDRESS (HOST:PORT of a "
                   "`ray start --head`), or none: a cluster started on this machine, else a "
                   "local one (needs pip install shellnoise[farm])")
    p.add_argument("--farm-workers", type=int, default=None, metavar="N",
                   help="with --farm and no ADDRESS: start a local cluster of N CPUs")
    p.add_argument("--task-cpus", type=int, default=1, metavar="N",
                   help="CPUs (and Dr.Jit threads) each farm task takes (default 1)")


def worker_env() -> dict:
    """The runtime environment of every task: the driver's PYTHONPATH and package root first."""
    import mi_shellnoise
    root = os.path.dirname(os.path.dirname(os.path.abspath(mi_shellnoise.__file__)))
    paths = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    if os.path.basename(root) not in ("site-packages", "dist-packages"):
        paths.insert(0, root)          # a source checkout (an installed package is found anyway)
    seen = []
    for p in paths:
        if p not in seen:
            seen.append(p)
    return {"env_vars": {"PYTHONPATH": os.pathsep.join(seen)}}


def worker_id() -> str:
    """``host:pid`` of the process running this (a task's worker)."""
    return f"{platform.node()}:{os.getpid()}"


_CACHE: dict = {}


def worker_cache(key, build):
    """(object, built): the object this worker process holds under ``key``, built with
    ``build()`` on first use. One key is held at a time (a new key frees the old object)."""
    if key in _CACHE:
        return _CACHE[key], False
    _CACHE.clear()
    obj = build()
    _CACHE[key] = obj
    return obj, True


class Farm:
    """A connected Ray session (``session()`` makes one)."""

    def __init__(self, ray, task_cpus: int = 1, env: dict | None = None):
        self.ray = ray
        self.task_cpus = max(1e-3, float(task_cpus))     # Ray CPUs per task (may be fractional)
        self.threads = max(1, int(task_cpus))            # Dr.Jit threads of each task
        self.env = env                     # runtime_env of the tasks (None: inherited)
        self.max_in_flight = None          # tasks submitted at once (None: all of them)
        self.workers: set = set()          # worker ids that returned a result

    def cpus(self) -> int:
        return int(self.ray.cluster_resources().get("CPU", 0))

    def nodes(self) -> int:
        return sum(1 for n in self.ray.nodes() if n.get("Alive"))

    def put(self, obj):
        """A handle to ``obj`` in the object store, wrapped in a list so that Ray does not
        resolve it before the task runs: ``get(handle)`` in the task fetches it (once per
        worker, when its cache misses)."""
        return [self.ray.put(obj)]

    def map(self, fn, arg_lists, num_cpus: int | None = None):
        """Run ``fn(*args)`` for every args tuple as a Ray task; yields ``(index, result)`` in
        completion order. ``fn`` must be a module-level function (workers import it) returning
        a dict; its ``worker`` key (``worker_id()``) is counted in ``self.workers``."""
        ray = self.ray
        remote = ray.remote(fn).options(num_cpus=num_cpus or self.task_cpus,
                                        max_retries=MAX_RETRIES, retry_exceptions=False,
                                        **({"runtime_env": self.env} if self.env else {}))
        queue = list(enumerate(arg_lists))[::-1]
        pending = {}

        def submit():
            while queue and (self.max_in_flight is None or len(pending) < self.max_in_flight):
                i, a = queue.pop()
                pending[remote.remote(*a)] = i

        submit()
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    i = pending.pop(ref)
                    submit()
                    try:
                        res = ray.get(ref)
                    except Exception as e:
                        raise FarmError(task_error(e)) from None
                    if isinstance(res, dict) and "worker" in res:
                        self.workers.add(res["worker"])
                    yield i, res
        finally:
            for ref in pending:                     # an error or the caller stopped: cancel
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)

    def summary(self) -> str:
        return (f"farm: {len(self.workers)} worker process(es) took part "
                f"({self.nodes()} node(s), {self.cpus()} CPUs)")


def task_error(e: BaseException) -> str:
    """One line for a failed task: the task's own error (the scene's one-line message), or
    what Ray says happened to the worker."""
    cause = getattr(e, "cause", None)          # RayTaskError: the exception the task raised
    if isinstance(cause, BaseException):
        e = cause
    msg = str(e).strip().splitlines()
    if type(e).__module__.startswith("ray"):
        # Ray's own errors carry tracebacks and hints: keep the first line
        return f"farm: {type(e).__name__}: {msg[0] if msg else ''}"
    return msg[-1] if msg and isinstance(e, (ValueError, RuntimeError, OSError)) else \
        f"{type(e).__name__}: {msg[-1] if msg else ''}"


def get(handle):
    """The object behind ``Farm.put`` / ``Local.put`` (in a task or in this process)."""
    obj = handle[0]
    if type(obj).__name__ == "ObjectRef":
        import ray
        return ray.get(obj)
    return obj


class Local:
    """The same interface as ``Farm``, in this process, one item after the other (what a
    command does without ``--farm``)."""

    task_cpus = threads = 0

    def __init__(self):
        self.workers: set = set()

    def put(self, obj):
        return [obj]

    def map(self, fn, arg_lists, num_cpus=None):
        for i, a in enumerate(arg_lists):
            res = fn(*a)
            if isinstance(res, dict) and "worker" in res:
                self.workers.add(res["worker"])
            yield i, res

    def summary(self) -> str:
        return "local: 1 process"


@contextlib.contextmanager
def maybe_session(args):
    """``session(...)`` of a command's ``--farm`` options, or ``Local()`` without ``--farm``."""
    if getattr(args, "farm", None) is None:
        yield Local()
        return
    with session(args.farm, args.farm_workers, args.task_cpus) as f:
        yield f


def check_reachable(address: str, timeout: float = 5.0) -> None:
    """A ``HOST:PORT`` head must answer within ``timeout`` s: Ray itself would retry for many
    minutes before failing."""
    if "://" in address or ":" not in address:
        return                             # ray://, "auto", "local": Ray's own handling
    host, _, port = address.rpartition(":")
    try:
        import socket
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except (OSError, ValueError) as e:
        raise FarmError(f"--farm {address}: no Ray head answers there ({e}); start one with "
                        "`ray start --head --port PORT`, or give no ADDRESS for a local "
                        "cluster") from None


@contextlib.contextmanager
def session(address: str | None = "", workers: int | None = None, task_cpus: int = 1):
    """A ``Farm`` on the cluster at ``address`` ('' or None: this machine's, else a new local
    one; ``workers``: a new local one of that many CPUs). A Ray connection already open in this
    process is used as it is and left open; one opened here is shut down on exit. Tasks get
    ``worker_env()`` on a cluster joined here; the workers of a local cluster started by this
    process (or by its caller) inherit its environment already (and start seconds sooner)."""
    ray = ray_module()
    started, env = False, None
    if address:
        check_reachable(address)
    if not ray.is_initialized():
        kw = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR",
                  configure_logging=True)
        t = time.perf_counter()
        if not address:
            # a local cluster started here: Ray runs workers at nice 15 (so that its own
            # daemons stay responsive); the render is the user's foreground work, as it is
            # without --farm. A joined cluster keeps its own setting (RAY_worker_niceness).
            os.environ.setdefault("RAY_worker_niceness", "0")
            # and sends no usage statistics out of a render farm (Ray's default is to send)
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        if address:
            ray.init(address=address, **kw)
            env = worker_env()
        elif workers:
            ray.init(address="local", num_cpus=int(workers), **kw)
        else:
            ray.init(**kw)                 # this machine's cluster, else a new local one
            env = worker_env()
        started = True
        print(f"farm: connected in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    try:
        yield Farm(ray, task_cpus, env)
    finally:
        if started:
            ray.shutdown()
