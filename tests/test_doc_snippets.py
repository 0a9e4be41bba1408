"""Every ```python block of README.md and docs/*.md runs, each in a fresh interpreter (what a
reader pasting it would get) from the repository root.

A block may be skipped only with a stated reason, written on the line before its fence:
``<!-- snippet: skip (why) -->``, or left to the slow run (``pytest -m slow``) with
``<!-- snippet: slow (why) -->``; a marker without a reason is an error.
"""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)
MARK = re.compile(r"<!--\s*snippet:\s*(skip|slow)\s*(.*?)\s*-->\s*$")


def snippets():
    out = []
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = doc.read_text()
        for k, m in enumerate(FENCE.finditer(text)):
            line = text.count("\n", 0, m.start()) + 1
            before = text[:m.start()].rstrip("\n").rsplit("\n", 1)[-1]
            mark = MARK.search(before)
            kind, why = (mark.group(1), mark.group(2)) if mark else (None, None)
            out.append(pytest.param(doc, line, m.group(1), kind, why,
                                    marks=[pytest.mark.slow] if kind == "slow" else [],
                                    id=f"{doc.relative_to(ROOT)}:{line}"))
    return out


def test_blocks_found():
    found = {p.values[0].name for p in snippets()}
    assert "README.md" in found           # the parser sees the README's block


@pytest.mark.parametrize("doc, line, code, kind, why", snippets())
def test_snippet_runs(doc, line, code, kind, why, tmp_path):
    if kind is not None:
        assert why.strip("() "), f"{doc.name}:{line}: a {kind} block must say why"
    if kind == "skip":
        pytest.skip(why.strip("() "))
    path = tmp_path / f"{doc.stem}_{line}.py"
    path.write_text(code)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    r = subprocess.run([sys.executable, str(path)], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=3600 if kind == "slow" else 120)   # from the root
    assert r.returncode == 0, f"{doc.name}:{line} failed:\n{r.stderr[-3000:]}"


def test_readme_is_a_users_guide():
    """The README stays short (under 300 lines: set-up, a picture, the commands, pointers);
    every docs/ page it or docs/README.md links exists, and docs/README.md lists every page."""
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) < 300
    index = (ROOT / "docs" / "README.md").read_text()
    for link in re.findall(r"\]\((docs/[\w./-]+?)(?:#[\w-]+)?\)", text):
        assert (ROOT / link).exists(), link
    pages = {p.name for p in (ROOT / "docs").glob("*.md")} - {"README.md"}
    assert pages == set(re.findall(r"\]\(([\w-]+\.md)\)", index)), pages


def test_readme_scene_loads(tmp_path):
    """The README's small scene is a valid scene that grows blades."""
    from mi_shellnoise import scene
    text = (ROOT / "README.md").read_text()
    toml = re.search(r"^```toml[ \t]*\n(.*?)^```", text, re.S | re.M).group(1)
    path = tmp_path / "small.toml"
    path.write_text(toml)
    gs = scene.load(str(path)).noise().gaussians()
    assert len(gs) > 1000 and bool(gs.flat.all())
