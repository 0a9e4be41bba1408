"""Packaged scenes by name (``mi_shellnoise.catalog``): ``shellnoise reference grass`` works
wherever the package is installed, a real file always wins, ``shellnoise scenes`` lists them.
(The slow wheel test of test_packaging.py runs the names from an installed wheel.)"""
import os

import pytest

from mi_shellnoise import catalog
from mi_shellnoise.scene import SceneError, example_scene

from test_bad_input import refusal_faults, run_cli

PACKAGED = sorted(f[:-5] for f in os.listdir(os.path.dirname(example_scene("grass")))
                  if f.endswith(".toml"))


def test_every_packaged_scene_resolves_by_name_and_by_file_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                         # no such files here
    assert list(catalog.packaged()) == PACKAGED and "grass" in PACKAGED
    for name in PACKAGED:
        assert catalog.resolve(name) == catalog.resolve(name + ".toml") == example_scene(name)


def test_a_real_file_always_wins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for f in ("grass", "grass.toml"):
        (tmp_path / f).write_text("[scene]\nname = 'mine'\n")
        assert catalog.resolve(f) == f
    os.makedirs("sub")
    with pytest.raises(SceneError):      # a path with a folder is a path, never a name
        catalog.resolve("sub/grass")


def test_unknown_name_is_one_line_listing_the_packaged_ones(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SceneError) as e:
        catalog.resolve("grasss")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("grasss: scene file not found")
    assert all(n in msg for n in PACKAGED) and "shellnoise scenes" in msg


def c_reference_unknown_scene_name(t):
    return ["reference", "grasss", "-o", t / "g.exr"], ["grasss", "scene file not found", "grass"]


def test_unknown_scene_name_is_refused_cleanly(tmp_path):
    assert not (f := refusal_faults(tmp_path, c_reference_unknown_scene_name)), f


def test_scenes_command_lists_names_with_their_descriptions(capsys):
    from mi_shellnoise.commands import cli
    assert cli.main(["scenes"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for name in PACKAGED:
        row = next(ln for ln in lines if ln.split()[:1] == [name])
        desc = catalog.description(example_scene(name))
        assert len(desc) > 10 and desc in row
    assert cli.main(["scenes", "--paths"]) == 0
    assert example_scene("grass") in capsys.readouterr().out


def test_commands_take_a_packaged_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, lines, _, _ = run_cli(["impulses", "explicit", "-o", tmp_path / "e.npz"])
    assert rc == 0, lines
    assert (tmp_path / "e.npz").stat().st_size > 0
