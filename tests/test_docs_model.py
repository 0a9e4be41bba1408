"""docs/MODEL.md is the one model document: every citation of it names a section that exists,
every module and test it names exists, and no file cites anything outside the project."""
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "docs/MODEL.md"


def _files():
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    return [ROOT / f for f in out if (ROOT / f).is_file() and
            f.endswith((".py", ".md", ".glsl", ".comp", ".frag", ".vert", ".toml", ".sh"))]


def _slug(heading):
    s = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return s.replace(" ", "-")


def _sections():
    heads = re.findall(r"^## (\d+)\. (.+)$", MODEL.read_text(), re.M)
    return {int(n): _slug(f"{n}. {t}") for n, t in heads}


def test_sections_are_numbered_in_order():
    assert sorted(_sections()) == list(range(1, len(_sections()) + 1)) and len(_sections()) >= 10


def test_every_citation_names_an_existing_section_and_anchor():
    secs = _sections()
    bad = []
    for f in _files():
        text = f.read_text(errors="replace")
        for m in re.finditer(r"MODEL\.md", text):
            line = text[text.rfind("\n", 0, m.start()) + 1:text.find("\n", m.end())]
            if f != MODEL and "docs/MODEL.md" not in line and not (
                    f.parent.name == "docs" and re.search(r"\]\(MODEL\.md", line)):
                bad.append(f"{f.relative_to(ROOT)}: {line.strip()} (not docs/MODEL.md)")
        for n in re.findall(r"docs/MODEL\.md s(\d+)", text):
            if int(n) not in secs:
                bad.append(f"{f.relative_to(ROOT)}: section s{n} does not exist")
        for a in re.findall(r"MODEL\.md#([\w\-]+)", text):
            if a not in secs.values():
                bad.append(f"{f.relative_to(ROOT)}: anchor #{a} does not exist")
        if f == MODEL:
            for a in re.findall(r"\]\(#([\w\-]+)\)", text):
                if a not in secs.values():
                    bad.append(f"docs/MODEL.md: anchor #{a} does not exist")
    assert not bad, "\n".join(bad)


def test_named_modules_and_tests_exist():
    text = MODEL.read_text()
    names = set(re.findall(r"`((?:mi_shellnoise|realtime|tests|validation)/[\w/]+\.\w+)`", text))
    names |= {f"tests/{t}" for t in re.findall(r"`(test_\w+\.py)", text)}
    names |= {f"mi_shellnoise/{p}" for p in re.findall(r"`(mitsuba/\w+\.py)`", text)}
    names |= {f"realtime/{p}" for p in re.findall(r"`(shaders/\w+\.\w+)`", text)}
    assert len(names) > 30
    missing = sorted(n for n in names if not (ROOT / n).exists())
    assert not missing, missing


def test_every_model_module_has_a_section():
    text = MODEL.read_text()
    mods = [p.name for p in (ROOT / "mi_shellnoise" / "model").glob("*.py") if p.name != "__init__.py"]
    missing = [m for m in mods if f"mi_shellnoise/model/{m}" not in text]
    assert not missing, missing


def test_no_citation_outside_the_project():
    pat = re.compile(r"\.\./shared|/work/shared|shared/PLATFORM|PLATFORM_NOTES|\bissue \d|issues? #\d")
    bad = [f"{f.relative_to(ROOT)}:{i + 1}: {line.strip()}" for f in _files()
           if f.name != Path(__file__).name
           for i, line in enumerate(f.read_text(errors="replace").splitlines()) if pat.search(line)]
    assert not bad, "\n".join(bad)
