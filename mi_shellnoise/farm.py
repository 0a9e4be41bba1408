"""Ray plumbing of ``--farm``: a session on a local or remote Ray cluster and a map of one
function over many independent work items (reference passes, animation frames, validation
cases) that yields results as they finish.

- ``--farm`` alone joins the cluster Ray would (``RAY_ADDRESS``, else the cluster file of the
  last ``ray start --head`` here), once its head answers, else starts a local one with every
  core; ``--farm ADDRESS`` joins that cluster (``HOST:PORT`` of its head); ``--farm-workers N``
  starts a local one of N CPUs. A local cluster listens on loopback only; token
  authentication is required (``check_ray``; docs/FARM.md has the multi-machine recipe).
- Workers are separate processes: every task runs with the driver's ``PYTHONPATH`` prepended
  (a worktree or source checkout is found on nodes sharing the file system; elsewhere the
  installed package is used), and a task that touches Mitsuba imports ``mi_shellnoise.mitsuba``
  first in the worker, which points Dr.Jit at that machine's libLLVM.
- Faults: a task whose worker process or node is lost is retried by Ray (``MAX_RETRIES``); a
  task that raises (a bad scene, a bug) is not retried: the map cancels the rest and raises
  ``FarmError`` with the task's one-line error; a head that stops answering for
  ``HEAD_GRACE`` s raises ``HeadLost``; a head that does not answer is one line before Ray
  is asked to join it. Ray's own output goes to a log, not the terminal.
- Settings: every task runs under the driver's ``settings.Settings`` (``run_task``).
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
MIN_RAY = (2, 52)            # the first Ray with token authentication (RAY_AUTH_MODE=token)
POLL_S = 1.0                 # a map's wait between looks at the head
HEAD_GRACE = 10.0            # seconds a head may not answer before the run stops (HeadLost)
CONNECT_TIMEOUT = 5.0        # a head must accept a TCP connection within this
INIT_TIMEOUT = 120.0         # ray.init must return within this, or the process ends (one line)


class FarmError(RuntimeError):
    """A farm run that cannot go on (Ray missing, a task that failed): one line for the user."""


class HeadLost(FarmError):
    """The head stopped answering mid-run: what finished is the caller's to keep."""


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


def run_task(task_settings, fn, *args):
    """A task as the workers run it: ``fn(*args)`` under the driver's settings (the sandbox
    of ``--allow-path``, the memory budget: ``settings.Settings``), which travel with it."""
    from . import settings as settings_mod
    with settings_mod.use(task_settings):
        return fn(*args)


class Farm:
    """A connected Ray session (``session()`` makes one). ``settings``: those every task runs
    under (default: the current settings when the session opens); ``head``: the GCS address
    watched while a map waits (None: not watched)."""

    def __init__(self, ray, task_cpus: int = 1, env: dict | None = None, settings=None,
                 head: str | None = None):
        from . import settings as settings_mod
        self.ray = ray
        self.settings = settings or settings_mod.current()
        self.task_cpus = max(1e-3, float(task_cpus))     # Ray CPUs per task (may be fractional)
        self.threads = max(1, int(task_cpus))            # Dr.Jit threads of each task
        self.env = env                     # runtime_env of the tasks (None: inherited)
        self.max_in_flight = None          # tasks submitted at once (None: all of them)
        self.workers: set = set()          # worker ids that returned a result
        self.head = head
        self.lost = False                  # the head stopped answering (HeadLost raised)
        self._silent_since = None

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
        completion order, each under ``self.settings`` (``run_task``). ``fn`` must be a
        module-level function (workers import it) returning a dict; its ``worker`` key
        (``worker_id()``) is counted in ``self.workers``. While it waits, the head is watched
        (``watch_head``): one that stops answering raises ``HeadLost``."""
        ray = self.ray
        remote = ray.remote(run_task).options(num_cpus=num_cpus or self.task_cpus,
                                              max_retries=MAX_RETRIES, retry_exceptions=False,
                                              name=getattr(fn, "__name__", "task"),
                                              **({"runtime_env": self.env} if self.env
                                                 else {}))
        queue = list(enumerate(arg_lists))[::-1]
        pending = {}

        def submit():
            while queue and (self.max_in_flight is None or len(pending) < self.max_in_flight):
                i, a = queue.pop()
                pending[remote.remote(self.settings, fn, *a)] = i

        submit()
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
                if not done:
                    self.watch_head()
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
            if not self.lost:
                for ref in pending:                 # an error or the caller stopped: cancel
                    with contextlib.suppress(Exception):
                        ray.cancel(ref, force=True)

    def watch_head(self) -> None:
        """Raise ``HeadLost`` once the head has not accepted a connection for ``HEAD_GRACE``
        seconds (Ray itself would wait a minute, then end the process with its own text)."""
        if not self.head:
            return
        if reachable(self.head, min(POLL_S, 1.0)):
            self._silent_since = None
            return
        now = time.monotonic()
        self._silent_since = self._silent_since or now
        if now - self._silent_since >= HEAD_GRACE:
            self.lost = True
            raise HeadLost(f"farm: the Ray head at {self.head} stopped answering mid-run "
                           f"(nothing for {HEAD_GRACE:.0f} s)")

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

    def __init__(self, settings=None):
        from . import settings as settings_mod
        self.workers: set = set()
        self.settings = settings or settings_mod.current()

    def put(self, obj):
        return [obj]

    def map(self, fn, arg_lists, num_cpus=None):
        for i, a in enumerate(arg_lists):
            res = run_task(self.settings, fn, *a)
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
    with session(args.farm, args.farm_workers, args.task_cpus,
                 getattr(args, "settings", None)) as f:
        yield f


def _host_port(address: str):
    host, _, port = address.rpartition(":")
    return host.strip("[]"), int(port)


def reachable(address: str, timeout: float = CONNECT_TIMEOUT) -> bool:
    """Whether ``HOST:PORT`` accepts a TCP connection within ``timeout`` seconds."""
    import socket
    try:
        with socket.create_connection(_host_port(address), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


def check_reachable(address: str, timeout: float = CONNECT_TIMEOUT, what: str = "") -> None:
    """A ``HOST:PORT`` head must answer within ``timeout`` s: Ray itself would retry for many
    minutes before failing. ``what``: where the address came from (default: ``--farm``)."""
    if "://" in address or ":" not in address:
        return                             # ray://, "auto", "local": Ray's own handling
    if not reachable(address, timeout):
        raise FarmError(f"{what or '--farm ' + address}: no Ray head answers there (within "
                        f"{timeout:g} s); start one with `ray start --head --port PORT`, give "
                        "--farm ADDRESS of a running one, or --farm-workers N for a new local "
                        "cluster")


def is_loopback(address: str) -> bool:
    host = address.rpartition(":")[0].strip("[]") if ":" in address else address
    return host in ("localhost", "::1") or host.startswith("127.")


def check_ray(ray) -> None:
    """A Ray that authenticates its clients: at least ``MIN_RAY``, token authentication on
    (``RAY_AUTH_MODE=token``, Ray's default from 2.61, set here for older ones); a cluster
    without it runs code for whoever reaches its ports, so ``RAY_AUTH_MODE=disabled`` is
    refused."""
    try:
        have = tuple(int(x) for x in ray.__version__.split(".")[:2])
    except (AttributeError, ValueError):
        have = (0, 0)
    if have < MIN_RAY:
        raise FarmError(f"--farm needs Ray >= {MIN_RAY[0]}.{MIN_RAY[1]} (token authentication); "
                        f"this is Ray {getattr(ray, '__version__', '?')}: "
                        "pip install -U 'shellnoise[farm]'")
    mode = os.environ.get("RAY_AUTH_MODE", "")
    if mode.lower() == "disabled":
        raise FarmError("--farm: RAY_AUTH_MODE=disabled: a Ray cluster without token "
                        "authentication runs code for whoever reaches its ports; unset it "
                        "(docs/FARM.md: a cluster's token and network)")
    os.environ["RAY_AUTH_MODE"] = "token"


def cluster_file_address() -> str | None:
    """The head Ray itself would join for a bare ``ray.init()`` (``RAY_ADDRESS``, else the
    cluster file ``ray_current_cluster`` of the last ``ray start --head`` on this machine)."""
    try:
        from ray._private import services
        return services.get_ray_address_from_environment(None, None)
    except Exception:                  # noqa: BLE001 - Ray's private API moved: none known
        return None


def _target(address: str | None, workers: int | None):
    """(the address to join, or None for a new local cluster; where it came from)."""
    if address:
        check_reachable(address)
        return address, f"--farm {address}"
    if workers:
        return None, ""
    found = cluster_file_address()
    if found:                          # a stale file would make ray.init() retry for minutes
        check_reachable(found, what=f"--farm: {found} (named by Ray's cluster file "
                                    "ray_current_cluster, the last `ray start --head` here, "
                                    "or by RAY_ADDRESS)")
        return found, f"--farm (this machine's cluster at {found})"
    return None, ""


@contextlib.contextmanager
def local_only():
    """Ray's nodes started (or joined on this machine) inside bind to 127.0.0.1: their GCS,
    raylet, workers and agents listen on loopback only (Ray binds them there when the node's
    address is 127.0.0.1, which its Windows / macOS mode picks)."""
    from ray._private import ray_constants
    old_env = os.environ.get("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER")
    old = getattr(ray_constants, "ENABLE_RAY_CLUSTER", True)
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"        # the processes Ray starts
    ray_constants.ENABLE_RAY_CLUSTER = False                     # this driver
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = old
        if old_env is None:
            os.environ.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", None)
        else:
            os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = old_env


@contextlib.contextmanager
def _ray_output_to_log():
    """Ray's own output during the session (its C++ core's warnings on file descriptor 2,
    the coloured messages its error listener prints) goes to an unnamed temporary file, not
    the user's terminal; this process's own lines still reach the terminal. With
    SHELLNOISE_DEBUG=1 that output is shown at the end."""
    import tempfile
    log = tempfile.TemporaryFile()            # unnamed: nothing is left on disk
    saved = os.dup(2)
    stream = None
    real = sys.stderr
    try:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            if sys.stderr.fileno() == 2:                 # the terminal's stream: keep it there
                sys.stderr.flush()
                stream = os.fdopen(os.dup(saved), "w", buffering=1,
                                   encoding=getattr(sys.stderr, "encoding", None) or "utf-8",
                                   errors="replace")
                sys.stderr = stream
        os.dup2(log.fileno(), 2)
        yield
    finally:
        with contextlib.suppress(OSError):
            os.dup2(saved, 2)
        os.close(saved)
        if stream is not None:
            sys.stderr = real
            stream.close()
        if os.environ.get("SHELLNOISE_DEBUG"):
            log.seek(0)
            text = log.read().decode(errors="replace")
            if text.strip():
                print(f"farm: Ray's own output:\n{text.rstrip()}", file=sys.stderr)
        log.close()


def _quiet_error_listener(ray) -> None:
    """Ray's driver prints the cluster's error messages (a worker lost, memory pressure) in
    colour, several lines each, whatever ``log_to_driver`` says: one line each on stderr
    instead, the first time a message is seen."""
    try:
        from ray._private import worker as ray_worker
    except ImportError:
        return
    seen = set()

    def one_line(data, ignore_prefix=False):
        for line in data.get("lines", [])[:1]:
            text = " ".join(str(line).split())[:200]
            if text and text not in seen:
                seen.add(text)
                print(f"farm: ray: {text}", file=sys.stderr)
    if hasattr(ray_worker, "print_to_stdstream"):
        ray_worker.print_to_stdstream = one_line


def _init(ray, target, workers, where: str, kw: dict) -> None:
    """``ray.init`` bounded by ``INIT_TIMEOUT`` (past it: one line and the process ends, as
    Ray offers no way to cancel a connection it keeps retrying); its failures as one line."""
    import threading

    def give_up():
        print(f"error: {where or '--farm'}: Ray did not connect within {INIT_TIMEOUT:.0f} s "
              "(is it a Ray head of a compatible version?)", file=sys.stderr, flush=True)
        os._exit(2)
    watchdog = threading.Timer(INIT_TIMEOUT, give_up)
    watchdog.daemon = True
    watchdog.start()
    try:
        if target:
            ray.init(address=target, **kw)
        elif workers:
            ray.init(address="local", num_cpus=int(workers), **kw)
        else:
            ray.init(address="local", **kw)
    except Exception as e:             # noqa: BLE001 - Ray raises many kinds: one line
        with contextlib.suppress(Exception):
            ray.shutdown()
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:300]
        if type(e).__name__ == "AuthenticationError":
            raise FarmError(f"{where or '--farm'}: the Ray head refused this client's token "
                            f"({first.split('. ')[0]}); copy the head's token (`ray get-auth-token` there) to "
                            "~/.ray/auth_token here, or point RAY_AUTH_TOKEN_PATH at it") \
                from None
        raise FarmError(f"{where or '--farm'}: Ray could not start or connect "
                        f"({type(e).__name__}: {first})") from None
    finally:
        watchdog.cancel()


def _end(ray, farm) -> None:
    """Shut the session down; a lost head cannot answer, so Ray's shutdown is given a few
    seconds and then left (with the exit hook that would wait for it again)."""
    if farm is None or not farm.lost:
        ray.shutdown()
        return
    import atexit
    import threading
    t = threading.Thread(target=ray.shutdown, daemon=True)
    t.start()
    t.join(5.0)
    atexit.unregister(ray.shutdown)


@contextlib.contextmanager
def session(address: str | None = "", workers: int | None = None, task_cpus: int = 1,
            settings=None):
    """A ``Farm`` on the cluster at ``address`` ('' or None: this machine's running cluster,
    else a new local one; ``workers``: a new local one of that many CPUs), whose tasks run
    under ``settings`` (default: the current ones). A Ray connection already open in this
    process is used as it is and left open; one opened here is shut down on exit. A head is
    checked to answer before Ray is asked to join it, and watched while work waits on it;
    a local cluster listens on loopback only; token authentication is required
    (``check_ray``). Tasks get ``worker_env()`` on a cluster joined here; the workers of a
    local cluster started by this process inherit its environment already."""
    ray = ray_module()
    check_ray(ray)
    if ray.is_initialized():
        if address:
            check_reachable(address)
        yield Farm(ray, task_cpus, None, settings)
        return
    target, where = _target(address, workers)
    # a local cluster started here: Ray runs workers at nice 15 (so that its own daemons stay
    # responsive); the render is the user's foreground work, as it is without --farm. A
    # joined cluster keeps its own setting (RAY_worker_niceness). No usage statistics are
    # sent out of a render farm (Ray's default is to send); unretrieved errors of cancelled
    # tasks are not printed.
    if target is None:
        os.environ.setdefault("RAY_worker_niceness", "0")
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_IGNORE_UNHANDLED_ERRORS", "1")
    kw = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR",
              configure_logging=True)
    local = target is None or is_loopback(target)
    farm = None
    with (local_only() if local else contextlib.nullcontext()), _ray_output_to_log():
        t = time.perf_counter()
        _init(ray, target, workers, where, kw)
        try:
            _quiet_error_listener(ray)
            print(f"farm: connected in {time.perf_counter() - t:.1f} s", file=sys.stderr)
            head = ray.get_runtime_context().gcs_address if target else None
            farm = Farm(ray, task_cpus, worker_env() if target else None, settings, head)
            yield farm
        finally:
            _end(ray, farm)
