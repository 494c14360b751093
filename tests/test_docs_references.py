"""Every reference to the repository's docs can be followed: the file exists, and so does the section it names.

Scanned: the code (.py, .c, .toml, .txt) and the Markdown (.md) of the repository, README.md and BENCHMARKS.md
included. A reference is a path ``docs/…`` (``docs/theory/peec.md``, ``docs/img/seed-comparison/``), optionally
followed by a section ``§N`` or ``§N.M`` (``docs/theory/peec.md §3.2``, ``(docs/coupling-stability.md §3.1)``,
``docs/theory/peec.md §2–3``, ``docs/design.md §3, §6``); the section must be a numbered heading of that file
(``## 3. …``, ``### 3.2 …``). Relative Markdown links inside docs/ (``[peec.md](theory/peec.md)``) must name a file
too. And nothing may cite the design notes that are not in the repository (DESIGN.md, em_peec.md, sph_solid.md,
cosim_master.md, STYLE.md, REVIEW.md): what the code relies on is in docs/.
"""

from __future__ import annotations

import re
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SUFFIXES = {".py", ".c", ".toml", ".txt", ".md"}
#: folders that hold no source: environments, caches, build and run outputs (as in .gitignore)
SKIP_DIRS = {"__pycache__", "build", "dist", "out", "runs", "results", "node_modules"}

#: a docs path not preceded by another path character (so ``x/docs/y`` or a URL's ``/docs/`` is not one)
_SECTION = r"§\s?(\d+(?:\.\d+)*)"
REFERENCE = re.compile(
    r"(?<![\w./-])(docs/[\w./-]*[\w/])"  # the path; trailing punctuation is not part of it
    r"(?:`?\s*" + _SECTION + r"((?:\s*(?:[–-]\s*§?|,\s*§|\s+and\s+§)\s?\d+(?:\.\d+)*)*))?"
)
FURTHER_SECTION = re.compile(r"(\d+(?:\.\d+)*)")
MARKDOWN_LINK = re.compile(r"\]\(([^)\s#]+)(?:#[^)]*)?\)")
HEADING = re.compile(r"^#{1,6}\s+(\d+(?:\.\d+)*)\.?\s")
NOTES = re.compile(r"\b(?:DESIGN|em_peec|sph_solid|cosim_master|STYLE|REVIEW)\.md\b|\bDESIGN §")


def _files():
    for path in sorted(ROOT.rglob("*")):
        parts = path.relative_to(ROOT).parts
        if any(p.startswith(".") or p in SKIP_DIRS or p.endswith(".egg-info") for p in parts[:-1]):
            continue
        if path.is_file() and path.suffix in SUFFIXES:
            yield path


FILES = [p for p in _files() if p != Path(__file__).resolve()]


@cache
def _sections(path: Path) -> frozenset[str]:
    """The section numbers of a Markdown file's headings, outside fenced code blocks."""
    numbers, fenced = set(), False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced and (m := HEADING.match(line)):
            numbers.add(m.group(1))
    return frozenset(numbers)


def references(text: str) -> list[tuple[str, tuple[str, ...]]]:
    """(path, sections) of every docs reference in ``text``."""
    found = []
    for m in REFERENCE.finditer(text):
        sections = () if m.group(2) is None else (m.group(2), *FURTHER_SECTION.findall(m.group(3) or ""))
        found.append((m.group(1), sections))
    return found


def _line(text: str, index: int) -> int:
    return text.count("\n", 0, index) + 1


def _problems(path: Path) -> list[str]:
    text = path.read_text(encoding="utf-8", errors="replace")
    where = path.relative_to(ROOT)
    problems = []
    for m in REFERENCE.finditer(text):
        target_name, sections = references(m.group(0))[0]
        target = ROOT / target_name
        line = _line(text, m.start())
        if not target.exists():
            problems.append(f"{where}:{line}: {target_name} does not exist")
            continue
        for section in sections:
            if target.suffix != ".md" or section not in _sections(target):
                problems.append(f"{where}:{line}: {target_name} has no section {section}")
    if path.suffix == ".md" and path.is_relative_to(ROOT / "docs"):
        for m in MARKDOWN_LINK.finditer(text):
            link = m.group(1)
            if re.match(r"[a-z]+:", link):  # http:, https:, mailto:
                continue
            if not (path.parent / link).exists():
                problems.append(f"{where}:{_line(text, m.start())}: link {link} does not exist")
    return problems


def test_the_scan_sees_code_docs_and_readme():
    names = {p.relative_to(ROOT).as_posix() for p in FILES}
    assert {"README.md", "docs/design.md", "models/peec/model.py", "pyproject.toml"} <= names


def test_references_are_parsed_with_their_sections():
    assert references("see docs/theory/peec.md §3.2, and (docs/coupling-stability.md §3.1).") == [
        ("docs/theory/peec.md", ("3.2",)),
        ("docs/coupling-stability.md", ("3.1",)),
    ]
    assert references("docs/theory/peec.md §2–3; docs/design.md §3, §6 and §7; `docs/scenarios.md`; docs/img/a/") == [
        ("docs/theory/peec.md", ("2", "3")),
        ("docs/design.md", ("3", "6", "7")),
        ("docs/scenarios.md", ()),
        ("docs/img/a/", ()),
    ]
    assert references('`docs/x.md` §2 (docs/y.md, "A title"), docs/z.md §3, 4N connections. docs/w.md.') == [
        ("docs/x.md", ("2",)),
        ("docs/y.md", ()),
        ("docs/z.md", ("3",)),
        ("docs/w.md", ()),
    ]
    assert references("https://example.org/docs/y.md and models/docs/z.md") == []
    assert _sections(ROOT / "docs" / "theory" / "peec.md") >= {"1", "3", "3.2"}


def test_docs_references_name_a_file_and_a_section():
    problems = [problem for path in FILES for problem in _problems(path)]
    assert not problems, "\n".join(problems)


def test_the_design_notes_outside_the_repository_are_not_cited():
    cited = []
    for path in FILES:
        text = path.read_text(encoding="utf-8", errors="replace")
        cited += [f"{path.relative_to(ROOT)}:{_line(text, m.start())}: {m.group(0)}" for m in NOTES.finditer(text)]
    assert not cited, "cite docs/ instead:\n" + "\n".join(cited)
