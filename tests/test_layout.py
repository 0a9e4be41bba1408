"""The one layout (mi_shellnoise/layout.py): the cell record's slots, the constants every port
reads, and the definition's memory measured from it."""
import re

import numpy as np

from mi_shellnoise import layout, scene
from mi_shellnoise.model import impulses, kernel


def test_slots_are_disjoint_and_fit_the_record():
    used = [s for slots in layout.CELL_SLOTS.values() for s in slots]
    assert len(used) == len(set(used)) == layout.CELL_VALUES
    assert max(used) < layout.CELL_RECORD and layout.CELL_RECORD % 4 == 0
    assert layout.CELL_RECORD_BYTES == 4 * layout.CELL_RECORD


def test_pack_cells_puts_every_field_in_its_slots():
    sn = scene.load(scene.example_scene("grass")).noise()
    rec = layout.pack_cells(sn)
    assert rec.shape == (len(sn), layout.CELL_RECORD) and rec.dtype == np.float32
    ijk = rec[:, list(layout.CELL_SLOTS["ijk"])].view(np.int32)
    assert np.array_equal(ijk, sn.ijk)
    want = {"P_local": sn.P_local, "N": sn.N, "T": sn.T, "scale": sn.fields["scale"],
            "tint": sn.fields["tint"], "cut": sn.cut}
    want.update({k: sn.fields[k][:, None] for k in ("density", "bend", "spin")})
    for name, v in want.items():
        got = rec[:, list(layout.CELL_SLOTS[name])]
        assert np.array_equal(got, np.asarray(v, np.float32)), name
    assert np.any(sn.cut != 0)            # the grass plane is open: the cut slots are exercised


def test_the_model_and_the_shaders_read_the_same_constants():
    assert impulses.MAX_CANDIDATES == layout.MAX_CANDIDATES == len(impulses.count_table(1.0))
    assert kernel.MAX_GAUSSIANS == layout.MAX_GAUSSIANS
    from realtime import context
    src = context.source("impulses.comp")
    for k, v in layout.glsl_defines().items():
        assert f"#define {k} {v}\n" in src
    assert "count_table[MAX_CANDIDATES]" in src and "k < MAX_CANDIDATES" in src
    # struct Cell has one (i)vec4 per 4 slots of the record
    body = re.search(r"struct Cell \{([^}]*)\}", src).group(1)
    members = re.findall(r"\b(i?vec4)\s+\w+;", body)
    assert len(members) == layout.CELL_RECORD // 4 and len(body.split(";")) - 1 == len(members)
    assert "#define KG MAX_GAUSSIANS" in context.source("expand.comp")


def test_definition_bytes_from_the_layout():
    sn = scene.load(scene.example_scene("grass")).noise()
    want = (len(sn) * layout.CELL_RECORD_BYTES + sn.profile.size * 4 + layout.MAX_CANDIDATES * 4
            + len(sn.kernel) * layout.KERNEL_GAUSSIAN_FLOATS * 4)
    assert sn.definition_bytes() == want
