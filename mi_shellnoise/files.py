"""Files the project reads and writes: one module for both sides of the reliability promise.

Writing (every output of the project goes through ``atomic_path`` / ``atomic_write``):

- The data goes to a temporary file beside the output, ``.NAME.shellnoise-tmp-HOST-PID``, and
  is renamed over ``NAME`` when complete: readers see the old file or the new one, never a part.
- A temporary file whose process is gone (``kill -9``, a power cut) is removed by the next
  write of the same output: the host and the process id in its name say whose it is (a file of
  another host is left alone: a shared folder of a render farm).
- A new file gets the mode ``open()`` would give it (0666 less the umask); a file written over
  keeps its mode.
- ``check_outputs`` refuses, before any work, an output that is one of the command's inputs
  (same real path, or same device and inode: a hard link) and an output that exists and is not
  a regular file (a device such as /dev/null, a FIFO, a folder): renaming over those would
  replace them.

Reading (every file a scene names goes through ``input_path`` and ``open_input``):

- A scene reads files under its own folder and the packaged assets; any other folder must be
  allowed explicitly (``settings.Settings.allow_paths``: the command line's ``--allow-path
  DIR``; ``allow`` for Python users). Paths are compared
  after resolving symbolic links, so neither ``../..`` nor a link leaves the sandbox.
- Only regular files are opened (FIFOs, devices and folders are refused without blocking).
- ``.npy`` / ``.npz`` arrays are read header first: the shape, the type and the size the
  header claims are checked against the file and a size limit before anything is allocated
  (numeric types only, never pickles).

Errors are ``FileError`` (a ``ValueError``) with one line naming the file and the scene key.
"""
from __future__ import annotations

import contextlib
import math
import os
import socket
import stat
import threading
import zipfile

import numpy as np

TMP_TAG = ".shellnoise-tmp-"
MAX_ARRAY_BYTES = 1 << 31          # one array of a scene (a grid, per-vertex values, Gaussians)
MAX_INPUT_BYTES = 1 << 31          # a mesh file, an image
_ACTIVE: set[str] = set()          # temporary files this process is writing now
_LOCK = threading.Lock()


class FileError(ValueError):
    """A file that cannot be read or written safely; the message names file and key."""


# --------------------------------------------------------------------------- sandbox

def packaged_dirs() -> list[str]:
    """Folders of the packaged data every scene may read (the bunny, the example scenes and
    their arrays, the validation suites)."""
    from importlib import resources
    pkg = resources.files("mi_shellnoise")
    out = [os.path.realpath(str(pkg / d)) for d in ("assets", "scenes")]
    with contextlib.suppress(ModuleNotFoundError, TypeError):
        out.append(os.path.realpath(str(resources.files("validation"))))
    return out


def _under(path: str, root: str) -> bool:
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def input_path(base_dir: str, name, where: str, what: str = "scene", limits=None) -> str:
    """The real path of a file named by a scene (relative to ``base_dir``, the scene's
    folder), checked to lie under that folder, the packaged data or a folder of
    ``limits.allow_paths`` (``resources.Limits`` or ``settings.Settings``; None: no other
    folder), and to be a regular file. ``where``: the message prefix
    (``"s.toml: fields.density.file"``)."""
    if not isinstance(name, str) or not name or "\0" in name:
        raise FileError(f"{where}: expected a file name (a string), got {name!r}")
    base = os.path.realpath(base_dir or ".")
    real = os.path.realpath(os.path.join(base, os.path.expanduser(name)))
    roots = [base] + packaged_dirs() + list(getattr(limits, "allow_paths", ()))
    if not any(_under(real, r) for r in roots):
        folder = os.path.dirname(real)
        raise FileError(f"{where}: {name!r} is {real}, outside the {what}'s folder {base}: "
                        f"a {what} reads files under its own folder (and the packaged assets) "
                        f"unless allowed with --allow-path {folder}")
    check_regular(real, where, name)
    return real


def check_regular(path: str, where: str, name: str | None = None) -> None:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise FileError(f"{where}: {name}: not found (looked for {path})" if name else
                        f"{where}: {path} not found") from None
    except OSError as e:
        raise FileError(f"{where}: cannot read {path} ({e.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise FileError(f"{where}: {path} is {_kind(st.st_mode)}, expected a regular file")


def _kind(mode) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def open_input(path: str, where: str, max_bytes: int = MAX_INPUT_BYTES):
    """A binary file object of a regular file. The open never blocks (O_NONBLOCK: a FIFO is
    refused, not waited on) and the type is checked on the open file itself."""
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise FileError(f"{where}: {path} not found") from None
    except OSError as e:
        raise FileError(f"{where}: cannot read {path} ({e.strerror})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FileError(f"{where}: {path} is {_kind(st.st_mode)}, expected a regular file")
        if st.st_size > max_bytes:
            raise FileError(f"{where}: {path} holds {st.st_size} bytes, more than the "
                            f"{max_bytes} accepted")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes(path: str, where: str, max_bytes: int = MAX_INPUT_BYTES) -> bytes:
    with open_input(path, where, max_bytes) as f:
        return f.read()


# --------------------------------------------------------------------------- arrays

_NUMERIC = "biuf"     # bool, int, unsigned, float: what a scene's arrays may hold


def _array_from(f, avail: int, where: str, max_bytes: int, limits=None) -> np.ndarray:
    """One .npy stream (``avail`` bytes from the current position), header checked first:
    its size against ``max_bytes``, the file and the memory budget of ``limits`` (the array
    and the float64 copy its reader makes) before anything is allocated."""
    start = f.tell()
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            shape, fortran, dtype = np.lib.format._read_array_header(f, version)
    except (ValueError, EOFError, SyntaxError, TypeError, AttributeError) as e:
        raise FileError(f"{where}: not a .npy array ({_short(e)})") from None
    if dtype.hasobject or dtype.fields is not None or dtype.kind not in _NUMERIC:
        raise FileError(f"{where}: holds {dtype} values, expected numbers (bool, int or float)")
    count = math.prod(int(s) for s in shape)
    nbytes = count * dtype.itemsize
    if nbytes > max_bytes:
        raise FileError(f"{where}: its header claims shape {tuple(shape)} ({nbytes} bytes), "
                        f"more than the {max_bytes} bytes accepted")
    left = avail - (f.tell() - start)
    if left < nbytes:
        raise FileError(f"{where}: truncated: its header claims shape {tuple(shape)} "
                        f"({nbytes} bytes) but the file holds {max(left, 0)}")
    if limits is not None:           # the memory budget (resources.Limits.check_need)
        try:
            limits.check_need(nbytes + 8 * count, f"its header claims shape {tuple(shape)} "
                              f"({limits.fmt(nbytes)})", where)
        except ValueError as e:
            raise FileError(str(e)) from None
    flat = np.empty(count, dtype)
    buf = flat.view(np.uint8)
    got = 0
    while got < nbytes:                    # read in place: no second copy of the data
        n = f.readinto(memoryview(buf)[got:])
        if not n:
            break
        got += n
    if got != nbytes:
        raise FileError(f"{where}: truncated ({got} of {nbytes} bytes)")
    return flat.reshape(shape, order="F" if fortran else "C")


def _short(e) -> str:
    return str(e).splitlines()[0][:120] if str(e) else type(e).__name__


def load_npy(path: str, where: str, max_bytes: int = MAX_ARRAY_BYTES, limits=None) -> np.ndarray:
    """A numeric array from a .npy file (header and size checked before reading the data,
    against ``max_bytes`` and the memory budget of ``limits``)."""
    label = where if where.endswith(str(path)) else f"{where}: {path}"
    with open_input(path, where, max(max_bytes, MAX_INPUT_BYTES)) as f:
        return _array_from(f, os.fstat(f.fileno()).st_size, label, max_bytes, limits)


def load_npz(path: str, where: str, names, max_bytes: int = MAX_ARRAY_BYTES,
             optional=(), limits=None) -> dict:
    """Arrays ``names`` (and ``optional`` ones where present; ``optional=None``: every other
    array of the file) of an .npz file, each read header first (``load_npy``'s checks)."""
    label = where if where.endswith(str(path)) else f"{where}: {path}"
    with open_input(path, where) as f:
        try:
            z = zipfile.ZipFile(f)
        except (zipfile.BadZipFile, OSError, ValueError, EOFError) as e:
            raise FileError(f"{label}: not a valid .npz (zip) file ({_short(e)})") from None
        with z:
            members = {i.filename[:-4] if i.filename.endswith(".npy") else i.filename: i
                       for i in z.infolist()}
            out = {}
            extra = [n for n in members if n not in names] if optional is None else \
                [n for n in optional if n in members]
            for name in list(names) + extra:
                info = members.get(name)
                if info is None:
                    raise FileError(f"{label}: no array {name!r}; expected "
                                    f"{', '.join(names)} (has {', '.join(members) or 'none'})")
                if info.file_size > max_bytes + 4096:
                    raise FileError(f"{label}: array {name!r} claims {info.file_size} bytes, "
                                    f"more than the {max_bytes} accepted")
                try:
                    with z.open(info) as m:
                        out[name] = _array_from(m, info.file_size, f"{label}: {name}",
                                                max_bytes, limits)
                except FileError:
                    raise
                except (zipfile.BadZipFile, OSError, ValueError, EOFError, RuntimeError,
                        NotImplementedError) as e:
                    raise FileError(f"{label}: array {name!r} cannot be read, the file is "
                                    f"damaged or truncated ({_short(e)})") from None
                except Exception as e:      # zlib.error and friends of a corrupt member
                    raise FileError(f"{label}: array {name!r} cannot be read ({_short(e)})") \
                        from None
    return out


def load_image(path: str, where: str, max_pixels: int):
    """A PIL image of a regular file, refused before decoding when larger than ``max_pixels``
    (a small file can claim a huge image: a decompression bomb)."""
    import warnings

    from PIL import Image
    f = open_input(path, where)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            try:
                pic = Image.open(f)
            except Image.DecompressionBombError:
                raise FileError(f"{where}: {path} claims an image of more than {max_pixels} "
                                "pixels (a decompression bomb?); expected at most that") from None
            except (OSError, ValueError, SyntaxError) as e:
                raise FileError(f"{where}: cannot read {path} as an image ({_short(e)})") \
                    from None
        w, h = pic.size
        if w * h > max_pixels:
            pic.close()
            raise FileError(f"{where}: {path} is {w}x{h} pixels, more than the {max_pixels} "
                            "accepted")
        try:
            pic.load()
        except (OSError, ValueError, SyntaxError) as e:
            raise FileError(f"{where}: cannot decode {path} ({_short(e)})") from None
        return pic
    finally:
        f.close()


# --------------------------------------------------------------------------- writing

def umask() -> int:
    """The process's umask (read without changing it where /proc allows)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    with _LOCK:
        m = os.umask(0o022)
        os.umask(m)
    return m


def _host() -> str:
    return "".join(c if c.isalnum() or c in "._" else "_" for c in socket.gethostname()) or "host"


def temp_prefix(path: str) -> str:
    d, name = os.path.split(os.path.abspath(path))
    return os.path.join(d, "." + name + TMP_TAG)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True                         # someone else's live process
    except OSError:
        return True
    return True


def clean_stale(path: str) -> list[str]:
    """Remove the temporary files of ``path`` left by processes of this host that are gone;
    returns what was removed."""
    d, name = os.path.split(os.path.abspath(path))
    head = "." + name + TMP_TAG + _host() + "-"
    removed = []
    try:
        entries = os.listdir(d)
    except OSError:
        return removed
    for e in entries:
        if not e.startswith(head):
            continue
        pid_s = e[len(head):].split("-")[0]
        if not pid_s.isdigit():
            continue
        full, pid = os.path.join(d, e), int(pid_s)
        with _LOCK:
            mine = full in _ACTIVE
        # our own pid but not being written: a previous process of that pid left it
        if mine or (pid != os.getpid() and _alive(pid)):
            continue
        with contextlib.suppress(FileNotFoundError):
            os.unlink(full)
            removed.append(full)
    return removed


def check_outputs(outputs, inputs=(), where: str = "--output") -> None:
    """Refuse (``FileError``) outputs that are inputs of the command or exist as something
    other than a regular file; call it before the work, so nothing is spent on a refusal."""
    ins = []
    for p in inputs:
        if p is None:
            continue
        with contextlib.suppress(OSError):
            st = os.stat(p)
            ins.append((os.path.realpath(p), (st.st_dev, st.st_ino), p))
    seen = {}
    for out in outputs:
        if out is None:
            continue
        out = os.fspath(out)
        real = os.path.realpath(out)
        if real in seen:
            raise FileError(f"{where}: {out} is named twice as an output ({seen[real]})")
        seen[real] = out
        try:
            st = os.stat(real)
        except FileNotFoundError:
            st = None
        except OSError as e:
            raise FileError(f"{where}: cannot write {out} ({e.strerror})") from None
        if st is not None and not stat.S_ISREG(st.st_mode):
            raise FileError(f"{where}: {out} is {_kind(st.st_mode)}; refusing to replace it "
                            "with a regular file (name a file)")
        for r, ident, name in ins:
            if real == r or (st is not None and (st.st_dev, st.st_ino) == ident):
                raise FileError(f"{where}: {out} is an input of this command ({name}); "
                                "refusing to write over it (name another output)")


@contextlib.contextmanager
def atomic_path(path, *, inputs=()):
    """Yield a temporary path beside ``path`` (created empty, with the mode the output will
    have); on success it is renamed to ``path``; on failure removed. Stale temporary files of
    the same output (dead processes, this host) are removed first. An I/O error of the write
    (disk full, a read-only or unwritable folder) is a ``FileError`` naming ``path``, never the
    temporary file (``write_error``)."""
    path = os.fspath(path)
    real = os.path.realpath(path)          # a link to a file: the file it names is written
    check_outputs([real], inputs, where=path)
    d = os.path.dirname(real)
    try:
        os.makedirs(d, exist_ok=True)
    except OSError as e:
        raise write_error(path, e) from None
    clean_stale(real)
    try:
        mode = stat.S_IMODE(os.stat(real).st_mode)     # written over: keeps its mode
    except FileNotFoundError:
        mode = 0o666 & ~umask()
    tmp, fd = _create_temp(path, real)
    try:
        os.fchmod(fd, mode)
    finally:
        os.close(fd)
    try:
        try:
            yield tmp
            os.chmod(tmp, mode)             # a writer that recreated the file: mode again
            os.replace(tmp, real)
        except Exception as e:              # noqa: BLE001 - I/O errors name the output
            err = _io_error(path, tmp, e)
            if err is None:
                raise
            raise err from None
        _sync_dir(d)
    finally:
        with _LOCK:
            _ACTIVE.discard(tmp)
        if os.path.lexists(tmp):
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def _create_temp(path: str, real: str):
    """(name, fd) of a new temporary file beside ``real`` (``temp_prefix`` + host + pid)."""
    base = temp_prefix(real) + f"{_host()}-{os.getpid()}"
    for n in range(1000):
        cand = base if n == 0 else f"{base}-{n}"
        try:
            fd = os.open(cand, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            continue
        except OSError as e:
            raise write_error(path, e) from None
        with _LOCK:
            _ACTIVE.add(cand)
        return cand, fd
    raise FileError(f"{path}: cannot create a temporary file in {os.path.dirname(real)}")


# errno -> what it means for the output (the folder named where it is the folder's fault)
_WHY = {"ENOSPC": "no space left on the device of {d}", "EDQUOT": "disk quota exceeded in {d}",
        "EROFS": "{d} is on a read-only file system", "EACCES": "{d} is not writable here",
        "EPERM": "{d} is not writable here", "EFBIG": "the file is too large for {d}",
        "EIO": "an input/output error on the device of {d}"}


def write_error(path: str, e: OSError) -> FileError:
    """One line naming the output ``path`` (never the temporary file) and why it failed."""
    import errno
    name = errno.errorcode.get(e.errno or 0, "")
    d = os.path.dirname(os.path.abspath(path)) or "."
    why = _WHY.get(name, "{e}").format(d=d, e=e.strerror or _short(e))
    return FileError(f"{path}: cannot write it: {why}")


def _io_error(path: str, tmp: str, e: BaseException) -> FileError | None:
    """A writer's failure as ``write_error``, where it is an I/O error (an OSError, or a
    library's error about the temporary file, such as OpenEXR's text); None otherwise."""
    if isinstance(e, FileError):
        return None
    if isinstance(e, OSError) and e.errno is not None:
        return write_error(path, e)
    msg = str(e)
    if tmp in msg:
        import errno
        for code, text in ((errno.ENOSPC, "No space left on device"),
                           (errno.EDQUOT, "Disk quota exceeded"),
                           (errno.EROFS, "Read-only file system"),
                           (errno.EACCES, "Permission denied")):
            if text.lower() in msg.lower():
                return write_error(path, OSError(code, text))
        return FileError(f"{path}: cannot write it: {_short(msg.replace(tmp, path))}")
    return None


def _sync_dir(d: str) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(d, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path, data, inputs=(), fsync: bool = True) -> str:
    """Write ``data`` (bytes, str as UTF-8, or a callable ``write(binary file)``) to
    ``path`` atomically; returns the path."""
    with atomic_path(path, inputs=inputs) as tmp:
        with open(tmp, "r+b") as f:
            f.truncate(0)
            if callable(data):
                data(f)
            else:
                f.write(data.encode("utf-8") if isinstance(data, str) else bytes(data))
            f.flush()
            if fsync:
                os.fsync(f.fileno())
    return os.fspath(path)


def write_text(path, text: str, inputs=()) -> str:
    return atomic_write(path, text, inputs)


def save_npz(path, inputs=(), **arrays) -> None:
    """Compressed .npz written atomically (a file object, so numpy adds no suffix)."""
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays), inputs)


def save_npy(path, arr, inputs=()) -> None:
    atomic_write(path, lambda f: np.save(f, np.asarray(arr), allow_pickle=False), inputs)


def publish_dir(tmp, final, old) -> None:
    """Put the finished folder ``tmp`` at ``final`` (same filesystem) by renames: a folder
    already there is first renamed to the unused name ``old`` and removed after, so that a
    reader sees the old folder, none, or the new one, never a mix (validation's case folders)."""
    import shutil
    moved = False
    if os.path.exists(final):
        os.rename(final, old)
        moved = True
    os.rename(tmp, final)
    _sync_dir(os.path.dirname(os.path.abspath(os.fspath(final))))
    if moved:
        shutil.rmtree(old, ignore_errors=True)


__all__ = ["FileError", "input_path", "check_regular", "open_input",
           "read_bytes", "load_npy", "load_npz", "load_image", "check_outputs", "atomic_path",
           "atomic_write", "write_text", "save_npz", "save_npy", "clean_stale", "umask",
           "publish_dir"]
