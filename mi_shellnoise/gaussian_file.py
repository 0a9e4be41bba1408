"""The ``.npz`` of world Gaussians: the one writer and reader of the format.

``shellnoise impulses`` and ``shellnoise demo`` write it; scenes (``[impulses] file``) and the
Mitsuba plugins (``filename = "g.npz"``) read it. Arrays (world space, one row per Gaussian):

    means (N, 3), covariances (N, 3, 3), masses (N,), colours (N, 3)    float64, required
    impulse (N,) int64       the impulse (kernel) each Gaussian belongs to; default: its own
    flat (N,) bool           sheets (one zero scale); default: from the covariance's rank
    truncation ()            Mahalanobis radius r_c of every Gaussian (docs/MODEL.md s2)
    camera_origin, camera_target, camera_up (3,), camera_fov_y_deg (), resolution (2,) int64
    (width, height), background (3,)                                    optional

Masses are the untruncated integrals (docs/MODEL.md s2). Files are read with
``allow_pickle=False`` (a file is data, never code) and written atomically. What is read back
is what was written: the same covariances, masses, colours, kernels (``impulse``), sheets and
truncation (tests/test_gaussian_file.py).
"""
from __future__ import annotations

import numpy as np

from .camera import Camera
from .model.gaussian import GaussianSet
from .model.limits import MAX_COORD, MAX_MASS, MAX_RADIANCE, SCALE_RANGE

REQUIRED = ("means", "covariances", "masses", "colours")
CAMERA_KEYS = ("camera_origin", "camera_target", "camera_up", "camera_fov_y_deg", "resolution")


class GaussianFileError(ValueError):
    """A message naming the file, the array and what was expected."""


def write(path: str, gs: GaussianSet, camera: Camera | None = None, background=None,
          inputs=()) -> None:
    """Write ``gs`` (and the camera and background, when given) to ``path`` (atomically;
    refused where ``path`` is one of ``inputs``: ``files.check_outputs``)."""
    from .imageio import save_npz
    arrays = dict(means=gs.mean, covariances=gs.covariance(), masses=gs.mass, colours=gs.colour,
                  impulse=np.asarray(gs.impulse, np.int64), flat=gs.flat,
                  truncation=np.float64(gs.truncation))
    if camera is not None:
        arrays.update(camera_origin=np.asarray(camera.origin, float),
                      camera_target=np.asarray(camera.target, float),
                      camera_up=np.asarray(camera.up, float),
                      camera_fov_y_deg=np.float64(camera.fov_y_deg),
                      resolution=np.asarray(camera.resolution, np.int64))
    if background is not None:
        arrays["background"] = np.asarray(background, float).reshape(3)
    save_npz(path, inputs, **arrays)


def _open(path: str, where: str, settings=None) -> dict:
    """Every array of the file, each header checked before it is read (``files.load_npz``:
    a regular file, numeric types, sizes the file holds, no pickles)."""
    from . import files, resources
    try:
        return files.load_npz(path, where, (), optional=None, limits=resources.Limits(settings))
    except files.FileError as e:
        raise GaussianFileError(str(e)) from None


def check_covariances(cov: np.ndarray, where: str) -> None:
    """Each covariance must be symmetric and positive semi-definite with at most one zero
    eigenvalue (a sheet), its sigmas in ``SCALE_RANGE``: nothing is symmetrised or clipped,
    so a damaged file is refused rather than rendered as something else."""
    if not len(cov):
        return
    big = np.maximum(np.abs(cov).max((1, 2)), 1e-300)
    asym = np.abs(cov - np.swapaxes(cov, 1, 2)).max((1, 2)) > 1e-9 * big
    if asym.any():
        i = int(np.argmax(asym))
        raise GaussianFileError(f"{where}: covariances[{i}] is not symmetric "
                                f"({np.round(cov[i], 12).tolist()}); expected a symmetric "
                                "positive semi-definite 3x3 matrix")
    w = np.linalg.eigvalsh(cov)                       # ascending
    top = np.maximum(w[:, 2], 1e-300)
    for mask, what in ((w[:, 0] < -1e-12 * top, "is indefinite (a negative eigenvalue)"),
                       (w[:, 1] <= 1e-14 * top, "has rank < 2 (a line or a point)")):
        if mask.any():
            i = int(np.argmax(mask))
            raise GaussianFileError(f"{where}: covariances[{i}] {what}, eigenvalues "
                                    f"{w[i].tolist()}; expected a symmetric positive "
                                    "semi-definite 3x3 matrix with at most one zero eigenvalue")
    sig = np.sqrt(np.clip(w, 0, None))
    sheet = w[:, 0] <= 1e-14 * top
    lo, hi = SCALE_RANGE
    bad = (sig[:, 2] > hi) | (sig[:, 1] < lo) | (~sheet & (sig[:, 0] < lo))
    if bad.any():
        i = int(np.argmax(bad))
        raise GaussianFileError(f"{where}: covariances[{i}]: sigmas {sig[i].tolist()}, "
                                f"expected in [{lo:g}, {hi:g}] (or one exactly 0: a sheet)")


def read(path: str, truncation: float | None = None, where: str | None = None,
         settings=None) -> GaussianSet:
    """The Gaussians of ``path``. ``truncation``: what the reader expects (a scene's
    ``shell.truncation``); a file that stores another one is an error, a file that stores none
    gets it (else 3). ``settings``: whose memory budget the arrays must fit."""
    where = where or str(path)
    z = _open(path, where, settings)
    missing = [k for k in REQUIRED if k not in z]
    if missing:
        raise GaussianFileError(f"{where}: missing array(s) {', '.join(missing)}; expected "
                                f"{', '.join(REQUIRED)}")
    try:
        arrs = {k: z[k].astype(np.float64) for k in REQUIRED}
    except (TypeError, ValueError):
        raise GaussianFileError(f"{where}: {', '.join(REQUIRED)} must be numeric") from None
    n = len(arrs["means"]) if arrs["means"].ndim else 0
    shapes = {"means": (n, 3), "covariances": (n, 3, 3), "masses": (n,), "colours": (n, 3)}
    ranges = {"means": (-MAX_COORD, MAX_COORD), "covariances": (-MAX_COORD ** 2, MAX_COORD ** 2),
              "masses": (0.0, MAX_MASS), "colours": (0.0, MAX_RADIANCE)}
    for k, s in shapes.items():
        if arrs[k].shape != s:
            raise GaussianFileError(f"{where}: {k} has shape {arrs[k].shape}, expected {s}")
        a, (lo, hi) = arrs[k], ranges[k]
        bad = ~(np.isfinite(a) & (a >= lo) & (a <= hi))
        if bad.any():
            i = int(np.argwhere(bad)[0][0])
            what = "non-finite values" if not np.all(np.isfinite(a[i])) else "values"
            raise GaussianFileError(f"{where}: {k}[{i}] has {what} {np.asarray(a[i]).tolist()}"
                                    f"; expected finite numbers in [{lo:g}, {hi:g}]")
    check_covariances(arrs["covariances"], where)
    impulse = flat = None
    if "impulse" in z:
        impulse = z["impulse"]
        if impulse.shape != (n,) or not np.issubdtype(impulse.dtype, np.integer):
            raise GaussianFileError(f"{where}: impulse must be ({n},) integers, got "
                                    f"{impulse.shape} {impulse.dtype}")
        impulse = impulse.astype(np.int64)
    if "flat" in z:
        flat = z["flat"]
        if flat.shape != (n,) or flat.dtype != bool:
            raise GaussianFileError(f"{where}: flat must be ({n},) booleans, got {flat.shape} "
                                    f"{flat.dtype}")
    rc = truncation
    if "truncation" in z:
        stored = z["truncation"]
        if stored.shape != () or not np.isfinite(stored) or not float(stored) > 0:
            raise GaussianFileError(f"{where}: truncation must be one positive number, got "
                                    f"{stored.tolist()}")
        if truncation is not None and float(stored) != float(truncation):
            raise GaussianFileError(f"{where}: truncation: the file's Gaussians are truncated at "
                                    f"{float(stored):g}, expected {float(truncation):g} (set "
                                    "shell.truncation to the file's value, or leave it out)")
        rc = float(stored)
    try:
        return GaussianSet.from_covariance(arrs["means"], arrs["covariances"], arrs["masses"],
                                           arrs["colours"], 3.0 if rc is None else rc,
                                           impulse=impulse, flat=flat)
    except ValueError as e:
        raise GaussianFileError(f"{where}: {e}") from None


def read_camera(path: str, where: str | None = None) -> tuple[Camera | None, tuple | None]:
    """(camera, background) stored in ``path``, each None where the file has none."""
    z = _open(path, where or str(path))
    cam = None
    if all(k in z for k in CAMERA_KEYS):
        cam = Camera(tuple(map(float, z["camera_origin"])), tuple(map(float, z["camera_target"])),
                     tuple(map(float, z["camera_up"])), float(z["camera_fov_y_deg"]),
                     tuple(int(v) for v in z["resolution"]))
    bg = tuple(map(float, z["background"])) if "background" in z else None
    return cam, bg
