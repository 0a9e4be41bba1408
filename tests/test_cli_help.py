"""The command line explains itself: every option of every (sub)command has help, every
subcommand a description, no reST markup in --help, and SHELLNOISE_DEBUG means what it says."""
import argparse
import sys

import pytest

from mi_shellnoise.commands import cli

from test_bad_input import run_cli


def parsers():
    """(path, parser) of the whole tree, every subcommand configured (as for --help)."""
    saved = sys.argv
    sys.argv = ["shellnoise", "--help"]          # build_parser configures every subcommand
    try:
        root = cli.build_parser()
    finally:
        sys.argv = saved
    out, todo = [], [("shellnoise", root)]
    while todo:
        path, p = todo.pop()
        out.append((path, p))
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                todo += [(f"{path} {n}", q) for n, q in a.choices.items()]
    return out


def test_tree_holds_every_subcommand_and_bench_target():
    paths = {path for path, _ in parsers()}
    assert {f"shellnoise {n}" for n in cli.SUBCOMMANDS} <= paths
    from mi_shellnoise.commands import bench
    assert {f"shellnoise bench {t}" for t in ["model", *bench.TARGETS]} <= paths


def test_every_option_has_help():
    missing = [f"{path} {'/'.join(a.option_strings) or a.dest}"
               for path, p in parsers() for a in p._actions
               if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))
               and a.help != argparse.SUPPRESS and not str(a.help or "").strip()]
    assert not missing, "options without help:\n" + "\n".join(missing)


def test_every_subcommand_has_a_description():
    bare = [path for path, p in parsers() if path != "shellnoise" and not p.description]
    assert not bare, bare


def test_no_rest_markup_in_help():
    bad = []
    for path, p in parsers():
        texts = [p.description, p.epilog, *(a.help for a in p._actions)]
        bad += [f"{path}: {t[:60]}" for t in texts if t and ("``" in t or ":py:" in t)]
    assert not bad, bad


@pytest.mark.parametrize("value", ["0", "", "false", "no", "off"])
def test_debug_off_is_one_line(tmp_path, monkeypatch, value):
    monkeypatch.setenv("SHELLNOISE_DEBUG", value)
    rc, lines, _, _ = run_cli(["impulses", tmp_path / "none.toml", "-o", tmp_path / "x.npz"])
    assert rc == 2 and len(lines) == 1 and "scene file not found" in lines[0], lines


@pytest.mark.parametrize("value", ["1", "true", "yes", "TRUE"])
def test_debug_on_shows_the_traceback(tmp_path, monkeypatch, value):
    monkeypatch.setenv("SHELLNOISE_DEBUG", value)
    from mi_shellnoise.scene import SceneError
    with pytest.raises(SceneError):             # raised: Python prints the traceback
        cli.main(["impulses", str(tmp_path / "none.toml"), "-o", str(tmp_path / "x.npz")])
