"""Every file the docs name exists: the README's, docs/'s and the notebooks' repository paths and relative links
(issue 43, item 9). A path that is gone may be named only in a paragraph that says which commit holds it
(``git show 64835b7:benchmarks/...``, ``removed since: commit ...``); an upper-case segment is a placeholder
(``results/signals/NAME``)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")), *sorted((ROOT / "notebooks").glob("*.ipynb"))]
REPO_PATH = re.compile(r"(?<![\w./-])((?:birl_jax|tests|benchmarks|docs|notebooks|results|\.ci)/[\w./-]*[\w/])")
LINK = re.compile(r"\]\(([^)#\s]+)")
COMMIT = re.compile(r"\b(?:commit|git show|git checkout)\s+[0-9a-f]{7,40}\b")


def _mentions(doc: Path):
    """``(path, paragraph)`` of each repository path and relative link in ``doc``."""
    for paragraph in re.split(r"\n\s*\n", doc.read_text(encoding="utf-8")):
        for match in REPO_PATH.finditer(paragraph):
            yield match.group(1), paragraph
        for match in LINK.finditer(paragraph):
            target = match.group(1)
            if not re.match(r"[a-z]+:", target):  # http:, mailto:
                yield str((doc.parent / target).resolve().relative_to(ROOT)), paragraph


def _exists(path: str) -> bool:
    path = path.rstrip(".")
    return (ROOT / path).exists() or any(re.fullmatch(r"[A-Z][A-Z_]+", part) for part in path.split("/"))


@pytest.mark.parametrize("doc", DOCS, ids=lambda doc: str(doc.relative_to(ROOT)))
def test_every_path_the_docs_name_exists(doc):
    missing = sorted({path for path, paragraph in _mentions(doc) if not _exists(path) and not COMMIT.search(paragraph)})
    assert missing == [], f"{doc.relative_to(ROOT)} names files that do not exist: {missing}"


def test_the_check_sees_a_missing_path(tmp_path):
    """The pattern finds what a doc names (a check that matched nothing would pass every doc)."""
    found = [path for path, _ in _mentions(ROOT / "README.md")]
    assert "docs/results.md" in found and "benchmarks/full_experiment.py" in found
    assert not _exists("benchmarks/rerun_runs.py") and _exists("results/signals/NAME")
    assert not _exists("docs/README.md")  # an upper-case file name is a file, not a placeholder
