"""Constants and the cell record shared by the numpy model, the Dr.Jit port and the GLSL port.

One source for the numbers every port must agree on (docs/MODEL.md s8, s9):

    MAX_CANDIDATES   candidates per cell: the length of the count table (impulses step 1)
    MAX_GAUSSIANS    Gaussians per kernel (docs/MODEL.md s1)
    CELL_SLOTS       what a cell carries to the device, and where in its record

The GLSL shaders get the constants as ``#define``s (``glsl_defines``; ``realtime.context``
adds them to every shader), and the cell record as ``pack_cells``'s float32 rows, read by
``struct Cell`` in ``realtime/shaders/impulses.comp`` (std430: seven vec4; the GPU impulse
tests hold that struct to this layout by comparing whole impulse sets with numpy's). The
Dr.Jit port keeps the same fields as separate arrays, without the padding.

Memory of the definition (docs/PERFORMANCE.md) is measured from this layout:
``CELL_RECORD_BYTES`` per cell as uploaded.
"""
from __future__ import annotations

import numpy as np

MAX_CANDIDATES = 64         # a power of 2: the Dr.Jit port's count search halves it
MAX_GAUSSIANS = 8

# name -> float32 slots of the record (ijk: the bits of int32 cell coordinates). The cut is
# (e.x, e.y, e.z, c) of the open-boundary half-plane (cells.shell_cells), in the w slots;
# slot: the record's layer number (int32 bits, ijk.w), which seeds its hash (layer_key).
CELL_SLOTS = {
    "ijk": (0, 1, 2),
    "slot": (3,),
    "P_local": (4, 5, 6),
    "N": (8, 9, 10),
    "T": (12, 13, 14),
    "density": (16,),
    "bend": (17,),
    "spin": (18,),
    "scale": (20, 21, 22),
    "tint": (24, 25, 26),
    "cut": (7, 11, 15, 19),
}
CELL_RECORD = 28                                    # float32 slots: 7 vec4 (std430)
CELL_RECORD_BYTES = 4 * CELL_RECORD                 # per cell as uploaded (GLSL)
CELL_VALUES = sum(len(s) for s in CELL_SLOTS.values())   # used slots (Dr.Jit: no padding)
KERNEL_GAUSSIAN_FLOATS = 3 + 9 + 3 + 1 + 3          # offset, rotation, scales, mass, colour


def pack_cells(noise) -> np.ndarray:
    """(C, CELL_RECORD) float32 records of a ``ShellNoise``'s cells and baked fields."""
    f = noise.fields
    C = len(noise.ijk)
    rec = np.zeros((C, CELL_RECORD), np.float32)
    slot = getattr(noise, "slot", None)
    slot = np.zeros(C, np.int64) if slot is None else np.asarray(slot, np.int64)
    values = {"ijk": np.asarray(noise.ijk, np.int64).astype(np.int32).view(np.float32),
              "slot": slot.astype(np.int32).view(np.float32),
              "P_local": noise.P_local, "N": noise.N, "T": noise.T,
              "density": f["density"], "bend": f["bend"], "spin": f["spin"],
              "scale": f["scale"], "tint": f["tint"],
              "cut": noise.cut if getattr(noise, "cut", None) is not None else np.zeros((C, 4))}
    for name, slots in CELL_SLOTS.items():
        rec[:, list(slots)] = np.asarray(values[name]).reshape(C, len(slots))
    return rec


def definition_bytes(n_cells: int, profile_size: int, n_gaussians: int) -> int:
    """Device memory of a procedural definition: cell records, the profile image, the count
    table and the kernel's Gaussians."""
    return (n_cells * CELL_RECORD_BYTES + profile_size * 4 + MAX_CANDIDATES * 4
            + n_gaussians * KERNEL_GAUSSIAN_FLOATS * 4)


def glsl_defines() -> dict:
    """The constants as GLSL ``#define``s."""
    return {"MAX_CANDIDATES": MAX_CANDIDATES, "MAX_GAUSSIANS": MAX_GAUSSIANS,
            "CELL_RECORD_VEC4": CELL_RECORD // 4}
