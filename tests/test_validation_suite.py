"""End to end: `shellnoise validate smoke` with the real renderers, then again from the cache."""
import json

import pytest

from mi_shellnoise.commands import cli
from validation import methods


def test_smoke_suite_end_to_end(tmp_path):
    reg = methods.registry()
    for name in ("oit", "sorted", "mitsuba_ea"):
        if reg[name].missing():
            pytest.skip(f"{name} missing here: {reg[name].missing()}")
    out, cache = tmp_path / "out", tmp_path / "cache"
    table = tmp_path / "defaults.json"
    assert cli.main(["validate", "smoke", "-o", str(out), "--cache", str(cache), "--quiet",
                     "--write-defaults", str(table)]) == 0
    res = json.loads((out / "results.json").read_text())
    # the written defaults are the knee points of this run's own fronts
    from validation import defaults as vdefaults
    tab = json.loads(table.read_text())
    assert tab == json.loads((out / "defaults.json").read_text())
    assert set(tab["methods"]) == {"oit", "sorted"}
    for m, t in tab["methods"].items():
        used, cands = vdefaults.candidates(res, m)
        assert used == ["explicit/far", "explicit/close"] and len(cands) == 2
        assert cands[vdefaults.choose(cands)]["knobs"] == t["default"]
    assert [c["name"] for c in res["cases"]] == ["explicit/far", "explicit/close"]
    for c in res["cases"]:
        ref = c["reference"]
        assert not ref["cached"] and ref["spp"] >= 32
        assert ref["noise_rmse"] > 0
        assert ref["converged"] == (ref["noise_rmse"] <= ref["target_noise"])
        assert ref["oracle_check"]["mean_abs_diff"] < 0.02         # Mitsuba agrees with the oracle
        assert {p["method"] for p in c["points"]} == {"oit", "sorted", "mitsuba_ea"}
        for p in c["points"]:
            assert p["finite"] and p["ms"] > 0 and 0 <= p["metrics"]["flip"] <= 1
        assert c["fronts"]["flip"]
    assert "mitsuba_variant" in res["device"] and res["device"]["cores"]
    # a second run renders no reference: same content, same keys, from the cache
    out2 = tmp_path / "out2"
    assert cli.main(["validate", "smoke", "-o", str(out2), "--cache", str(cache), "--quiet"]) == 0
    res2 = json.loads((out2 / "results.json").read_text())
    for c1, c2 in zip(res["cases"], res2["cases"]):
        assert c2["reference"]["cached"] and c2["reference"]["key"] == c1["reference"]["key"]
        assert c2["reference"]["spp"] == c1["reference"]["spp"]
