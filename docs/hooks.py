"""MkDocs hooks (mkdocs.yml): the site's home page is the README, its changelog page CHANGELOG.md.

Both live at the repository's root, for GitHub and PyPI; here they become pages, their links rewritten for
the site: ``docs/X`` is the page or file ``X``, ``CHANGELOG.md`` the changelog page, and a link to another
file of the repository (a notebook, a script) its path in code, since the site does not carry it.
"""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = {"index.md": "README.md", "changelog.md": "CHANGELOG.md"}
_LINK = re.compile(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)")


def site_link(match: re.Match) -> str:
    """One Markdown link of a root file, as the site's page at ``docs/`` reads it."""
    bang, text, target = match.groups()
    if re.match(r"[a-z]+://|#|mailto:", target):
        return match.group(0)
    if target.startswith("docs/"):
        return f"{bang}[{text}]({target.removeprefix('docs/')})"
    if target == "CHANGELOG.md":
        return f"[{text}](changelog.md)"
    return f"{text} (`{target}`)" if text and text.strip("`") != target else f"`{target}`"


def root_page(name: str) -> str:
    """A root Markdown file's text with its links rewritten for the site."""
    return _LINK.sub(site_link, (ROOT / name).read_text(encoding="utf-8"))


def on_files(files, config):
    from mkdocs.structure.files import File  # here, so that the link rewriting is tested without MkDocs

    for page, source in PAGES.items():
        files.append(File.generated(config, page, content=root_page(source)))
    return files
