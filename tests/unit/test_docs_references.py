"""Every ``docs/...`` reference in the code and the docs names something that is in the repository.

A user has only the repository, so a comment, docstring or page that cites ``docs/<path>`` must
name an existing path; ``docs/<file> §N`` (or ``§N.M``, or a list such as ``§5, §13.1``) must
name a section whose heading starts with that number (``## 6. Offboard`` is ``§6``,
``### 2.1 PX4 ...`` is ``§2.1``); ``docs/<file>#anchor`` must name a heading whose GitHub-style
slug is the anchor. Nothing may point outside the repository at the team's shared notes
(``../shared``, the notes file, or "notes §N" citations): their facts are ``docs/px4-facts.md``,
under the same section numbers.
A Markdown file's relative links (``[x](px4.md#y)``) must resolve the same way.

Scanned: ``*.py`` and ``*.md`` under swarmlink/, mock_vehicle/, bench/, tests/ and docs/, plus
README.md; URLs are ignored, and so is this file (its examples are made up). The checker's own
tests at the bottom show that it fails on broken references.
"""

from __future__ import annotations

import posixpath
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCANNED_DIRS = ("swarmlink", "mock_vehicle", "bench", "tests", "docs")
SCANNED_FILES = ("README.md",)
SUFFIXES = (".py", ".md")
THIS_FILE = Path(__file__).resolve()

_URL = re.compile(r"\b[a-z][a-z0-9+.-]*://\S+", re.IGNORECASE)
_SECTION = r"§\d+(?:\.\d+)*"
#: ``docs/<path>``, then an optional ``#anchor``, then (after closing backticks or quotes, and
#: an optional opening parenthesis) an optional list of sections: ``§5, §13.1``, ``§5.3, §7 and
#: §14``. Not when ``docs/`` is the tail of a longer path (``x/docs/``, ``../docs/``).
_REFERENCE = re.compile(
    r"(?<![\w./-])docs/(?P<path>[\w./-]*\w)(?:#(?P<anchor>[\w-]+))?"
    r"(?P<sections>[`'\"*]*(?:[ \t]*\(?[ \t]*" + _SECTION
    + r"(?:[ \t]*(?:,|and|or|/)?[ \t]*" + _SECTION + r")*)?)"
)
_SECTION_NUMBER = re.compile(r"§(\d+(?:\.\d+)*)")

#: What may not appear at all: the shared folder, the notes file, and citations of "the notes".
FORBIDDEN = (
    (re.compile(r"\.\./shared\b"), "points at ../shared, outside the repository"),
    (re.compile(r"/work/shared\b"), "points at /work/shared, outside the repository"),
    (re.compile(r"px4-mavlink-notes"), "names the notes file, which is not in the repository"),
    (re.compile(r"\bSTYLE\.md\b"), "cites STYLE.md, which is not in the repository"),
    (re.compile(r"(?<![\w/.-])notes'?\s*\(?§\d"), 'cites "notes §N": cite docs/px4-facts.md §N'),
    (re.compile(r"\bthe notes'", re.IGNORECASE), 'cites "the notes": cite docs/px4-facts.md'),
)



@dataclass(frozen=True)
class Problem:
    where: str  # "path:line"
    what: str

    def __str__(self) -> str:
        return f"{self.where}: {self.what}"


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading (before the -1, -2 suffixes of repeated headings)."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # links and images: their text
    text = re.sub(r"<[^>]+>", "", text)  # inline HTML tags
    text = text.replace("`", "").replace("*", "")
    text = text.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)  # GitHub keeps letters, digits, _, - and spaces
    return text.replace(" ", "-")


def headings(markdown: str) -> list[str]:
    """ATX headings' texts, in order, skipping fenced code blocks."""
    found: list[str] = []
    fence: str | None = None
    for line in markdown.splitlines():
        stripped = line.lstrip()
        marker = re.match(r"(`{3,}|~{3,})", stripped)
        if marker:
            if fence is None:
                fence = marker.group(1)[0] * 3
            elif stripped.startswith(fence):
                fence = None
            continue
        if fence is None:
            match = re.match(r" {0,3}#{1,6}[ \t]+(.*?)(?:[ \t]+#+)?[ \t]*$", line)
            if match:
                found.append(match.group(1))
    return found


def anchors(markdown: str) -> set[str]:
    """Every anchor GitHub makes for the headings of ``markdown``, repeats numbered."""
    seen: dict[str, int] = {}
    out: set[str] = set()
    for heading in headings(markdown):
        slug = github_slug(heading)
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        out.add(slug if count == 0 else f"{slug}-{count}")
    return out


def section_numbers(markdown: str) -> set[str]:
    """The numbers headings start with: ``## 6. Offboard`` gives 6, ``### 13.10 X`` gives 13.10."""
    out: set[str] = set()
    for heading in headings(markdown):
        match = re.match(r"(\d+(?:\.\d+)*)\.?(?:\s|$)", heading)
        if match:
            out.add(match.group(1))
    return out


def check_text(text: str, where: str, read_doc) -> list[Problem]:
    """The problems of one file's ``text``; ``read_doc(relative path)`` is the text of a
    repository path, or None when there is no such file, or "" for a folder."""
    problems: list[Problem] = []
    for number, line in enumerate(text.splitlines(), 1):
        at = f"{where}:{number}"
        for pattern, why in FORBIDDEN:
            if pattern.search(line):
                problems.append(Problem(at, f"{why}: {line.strip()}"))
        for match in _REFERENCE.finditer(_URL.sub(" ", line)):
            path = "docs/" + match.group("path")
            target = read_doc(path)
            if target is None:
                problems.append(Problem(at, f"{path} does not exist"))
                continue
            anchor = match.group("anchor")
            if anchor is not None and anchor not in anchors(target):
                problems.append(Problem(at, f"{path} has no heading with the anchor #{anchor}"))
            numbers = _SECTION_NUMBER.findall(match.group("sections"))
            if numbers:
                have = section_numbers(target)
                for section in numbers:
                    if section not in have:
                        problems.append(Problem(
                            at, f"{path} has no section §{section} (no heading starts with"
                                f" {section!r})"))
    return problems


_MD_LINK = re.compile(r"!?\[[^\]]*\]\((?P<target>[^()\s]+)(?:\s+\"[^\"]*\")?\)")


def check_markdown_links(text: str, where: str, read_doc) -> list[Problem]:
    """The problems of a Markdown file's relative links (``[x](px4.md#y)``, ``[x](#y)``): each
    must name a repository path (relative to ``where``'s folder) and, with ``#``, a heading."""
    problems: list[Problem] = []
    folder = posixpath.dirname(where)
    for number, line in enumerate(text.splitlines(), 1):
        at = f"{where}:{number}"
        for match in _MD_LINK.finditer(line):
            target = match.group("target")
            if re.match(r"[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):
                continue  # a URL or mailto:
            path, _, anchor = target.partition("#")
            relative = posixpath.normpath(posixpath.join(folder, path)) if path else where
            if relative == ".." or relative.startswith("../") or posixpath.isabs(relative):
                problems.append(Problem(at, f"link {target} leaves the repository"))
                continue
            doc = read_doc(relative)
            if doc is None:
                problems.append(Problem(at, f"link {target}: {relative} does not exist"))
            elif anchor and anchor not in anchors(doc):
                problems.append(Problem(at, f"link {target}: {relative} has no heading with the"
                                            f" anchor #{anchor}"))
    return problems


def scanned_files() -> list[Path]:
    files = [REPO / name for name in SCANNED_FILES if (REPO / name).is_file()]
    for folder in SCANNED_DIRS:
        for path in sorted((REPO / folder).rglob("*")):
            if (path.suffix in SUFFIXES and path.is_file() and path.resolve() != THIS_FILE
                    and "__pycache__" not in path.parts):
                files.append(path)
    return files


def read_repo_doc(relative: str) -> str | None:
    path = REPO / relative
    if path.is_file():
        return path.read_text(encoding="utf-8", errors="replace")
    if path.is_dir():
        return ""
    return None


def test_the_scan_sees_the_code_and_the_docs() -> None:
    names = {path.relative_to(REPO).as_posix() for path in scanned_files()}
    for expected in ("README.md", "docs/px4-facts.md", "mock_vehicle/modes.py",
                     "tests/mock_vehicle/test_fuzz.py", "bench/bench_px4_response.py"):
        assert expected in names
    assert THIS_FILE.relative_to(REPO).as_posix() not in names


def test_px4_facts_sections_are_citable() -> None:
    """docs/px4-facts.md keeps the numbers §1-§15 (and the sub-sections the code cites)."""
    facts = read_repo_doc("docs/px4-facts.md")
    assert facts is not None
    have = section_numbers(facts)
    assert {str(n) for n in range(1, 16)} <= have
    assert {"2.1", "3.1", "3.2", "5.1", "5.2", "5.3", "5.4", "13.1", "13.10", "13.15"} <= have


def test_every_docs_reference_resolves() -> None:
    problems: list[Problem] = []
    for path in scanned_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        problems += check_text(text, path.relative_to(REPO).as_posix(), read_repo_doc)
    assert not problems, "broken or outside references:\n" + "\n".join(map(str, problems))


def test_markdown_links_resolve() -> None:
    problems: list[Problem] = []
    for path in scanned_files():
        if path.suffix == ".md":
            text = path.read_text(encoding="utf-8", errors="replace")
            problems += check_markdown_links(text, path.relative_to(REPO).as_posix(), read_repo_doc)
    assert not problems, "broken Markdown links:\n" + "\n".join(map(str, problems))


# -- the checker itself, on made-up files ----------------------------------------------------

_FAKE_DOCS = {
    "docs/facts.md": "# Facts\n\n## 1. Transport\n\n### 1.2 Ports\n\n## 13. Gotchas\n\n"
                     "### 13.10 Offboard start\n\n```\n## 99. in a code block\n```\n"
                     "## The `HEARTBEAT` (1 Hz, always!)\n\n## Repeated\n\n## Repeated\n",
    "docs/img": "",
}


def _check(line: str) -> list[str]:
    return [p.what for p in check_text(line, "x.py", _FAKE_DOCS.get)]


@pytest.mark.parametrize("line", [
    "# see docs/facts.md",
    "# see docs/facts.md §1 and `docs/facts.md` §1.2.",
    '"""Decoded as PX4 does (docs/facts.md §1, §13.10)."""',
    "# the tables of docs/facts.md (§1, §1.2 HEARTBEAT table)",
    "# ``docs/facts.md`` §1, §13.10, the rest",
    "# docs/facts.md §13.",
    "[facts](docs/facts.md#the-heartbeat-1-hz-always)",
    "[again](docs/facts.md#repeated-1) [dir](docs/img)",
    "https://example.org/docs/missing.md §9 and https://docs.px4.io/main/en/x.html",
    "# ../docs/missing.md and site/docs/missing.md are not ours",
    "# the notes column of the table; keynotes §3",
])
def test_checker_accepts_good_references(line: str) -> None:
    assert _check(line) == []


@pytest.mark.parametrize("line, expected", [
    ("# see docs/missing.md", "docs/missing.md does not exist"),
    ("# see docs/facts.md §2", "docs/facts.md has no section §2"),
    ("# see docs/facts.md §1.3", "docs/facts.md has no section §1.3"),
    ("# see docs/facts.md §13.1", "docs/facts.md has no section §13.1"),  # 13.10 is not 13.1
    ("# (docs/facts.md §1, §14)", "docs/facts.md has no section §14"),
    # §99 is only in a code block
    ("# docs/facts.md §1.2 and §99", "docs/facts.md has no section §99"),
    ("[x](docs/facts.md#transport)", "docs/facts.md has no heading with the anchor #transport"),
    ("[x](docs/facts.md#repeated-2)", "docs/facts.md has no heading with the anchor #repeated-2"),
    ("# see ../shared/px4-mavlink-notes.md", "points at ../shared"),
    ("# see ../shared/px4-mavlink-notes.md", "names the notes file"),
    ("python bench/x.py --px4-sitl /work/shared/px4-sitl", "points at /work/shared"),
    ("# PX4 drops it (notes §6)", 'cites "notes §N"'),
    ("# the notes' recommended minimum (§3)", 'cites "the notes"'),
])
def test_checker_rejects_bad_references(line: str, expected: str) -> None:
    problems = _check(line)
    assert any(expected in what for what in problems), problems


@pytest.mark.parametrize("line, expected", [
    ("[ok](facts.md#1-transport) [ok](#repeated-1) [ok](img) [web](https://x.org/a.md)", None),
    ("![pic](img/missing.png)", "docs/img/missing.png does not exist"),
    ("[x](other.md)", "docs/other.md does not exist"),
    ("[x](facts.md#2-nothing)", "docs/facts.md has no heading with the anchor #2-nothing"),
    ("[x](#nowhere)", "docs/facts.md has no heading with the anchor #nowhere"),
    ("[x](../../shared/notes.md)", "leaves the repository"),
])
def test_markdown_link_checker(line: str, expected: str | None) -> None:
    docs = dict(_FAKE_DOCS, **{"docs/img/pic.png": "not markdown"})
    problems = [p.what for p in check_markdown_links(line, "docs/facts.md", docs.get)]
    if expected is None:
        assert problems == []
    else:
        assert any(expected in what for what in problems), problems


def test_github_slugs() -> None:
    assert github_slug("6. Offboard (`PX4: mavlink_receiver.cpp`, PX4 docs offboard)") == (
        "6-offboard-px4-mavlink_receivercpp-px4-docs-offboard")
    assert github_slug("Development") == "development"
    assert github_slug("[Real PX4](px4.md) & *MAVSDK*") == "real-px4--mavsdk"
