"""The docs as references: every page of docs/ (not docs/measurements/, the dated logs) is short enough
to read top to bottom, and what cites a page finds it: the relative links of README.md and docs/, every
`docs/X.md` named in the code, tests, benchmarks and docs, and every `docs/X.md, "Section"` citation
names a heading that page has."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
MAX_LINES = 300
REFERENCES = sorted(DOCS.glob("*.md"))
PAGES = [ROOT / "README.md", *REFERENCES, *sorted((DOCS / "measurements").glob("*.md"))]
CITING = [*PAGES, *sorted(ROOT.glob("readjax/**/*.py")), *sorted(ROOT.glob("experiments/*.py")),
          *sorted(p for p in ROOT.glob("tests/*.py") if p.name != Path(__file__).name), *sorted(p for p in ROOT.glob("benchmarks/*") if p.is_file()),
          ROOT / "Makefile"]
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
DOC_NAME = re.compile(r"docs/([\w./-]+\.md)")
CITATION = re.compile(r'docs/([\w-]+\.md)[,:]?\s*\(?\s*"([^"]{2,120})"')


def squash(text: str) -> str:
    """Whitespace collapsed to one space, backticks dropped, lower case: a heading and a citation of it
    broken over lines (in a docstring or a `#` comment) compare equal."""
    return re.sub(r"\s+", " ", text.replace("`", "")).strip().lower()


def headings(page: Path) -> list[str]:
    """The page's markdown headings (any level), outside code fences, squashed."""
    found, fence = [], False
    for line in page.read_text().splitlines():
        if line.startswith("```"):
            fence = not fence
        elif not fence and re.match(r"#{1,6} ", line):
            found.append(squash(line.lstrip("#")))
    return found


def joined(path: Path) -> str:
    """The file's text with its line breaks (and a comment's leading `#`) joined into spaces."""
    return re.sub(r"\n[ \t]*#?[ \t]*", " ", path.read_text(errors="replace"))


def test_there_are_references_to_check():
    assert len(REFERENCES) >= 10 and (DOCS / "measurements").is_dir()


@pytest.mark.parametrize("page", REFERENCES, ids=lambda p: p.name)
def test_a_reference_is_at_most_300_lines(page):
    n = len(page.read_text().splitlines())
    assert n <= MAX_LINES, (f"{page.relative_to(ROOT)} has {n} lines (at most {MAX_LINES}): move its dated "
                            f"measurements to docs/measurements/ or a second subject to a page of its own")


def test_relative_links_resolve():
    broken = [f"{page.relative_to(ROOT)}: {target}" for page in PAGES
              for target in LINK.findall(page.read_text())
              if not re.match(r"[a-z]+:", target) and not (page.parent / target).exists()]
    assert not broken, broken


def test_every_named_docs_page_exists():
    missing = sorted({f"{path.relative_to(ROOT)}: docs/{name}" for path in CITING
                      for name in DOC_NAME.findall(path.read_text(errors="replace"))
                      if not (DOCS / name).exists()})
    assert not missing, missing


def test_every_cited_section_is_a_heading_of_its_page():
    wrong = []
    for path in CITING:
        for name, section in CITATION.findall(joined(path)):
            page = DOCS / name
            if page.exists() and not any(h.startswith(squash(section)) for h in headings(page)):
                wrong.append(f'{path.relative_to(ROOT)}: docs/{name}, "{section}"')
    assert not wrong, wrong
