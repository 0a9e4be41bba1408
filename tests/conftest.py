import numpy as np
import pytest


def plane_cells(n=20, h=0.1, far=(0, 0, 0)):
    """Hand-made cells of the plane z = far_z: k in {-1, 0} straddle it (as cells.shell_cells
    would build them), normal +z, tangent +x."""
    off = np.floor(np.asarray(far, float) / h).astype(np.int64)
    i, j = np.meshgrid(np.arange(-n, n), np.arange(-n, n))
    ijk = np.concatenate([np.stack([i.ravel(), j.ravel(), np.full(i.size, k)], 1)
                          for k in (-1, 0)]) + off
    C = len(ijk)
    P = ijk * h + 0.5 * h
    P[:, 2] = far[2]
    fields = dict(density=np.ones(C), bend=np.zeros(C), spin=np.zeros(C), scale=np.ones((C, 3)),
                  tint=np.ones((C, 3)))
    return ijk, h, (P / h - ijk) * h, np.tile([0, 0, 1.0], (C, 1)), np.tile([1.0, 0, 0], (C, 1)), fields


@pytest.fixture
def plane():
    return plane_cells()
