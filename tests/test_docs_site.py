"""The documentation site (mkdocs.yml; .ci/run builds it with ``mkdocs build --strict``): every module of the
package has its place in the API reference, every reference page and guide page is in the navigation, and the
home page's links (the README's) are rewritten for the site."""

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api"


def _hooks():
    spec = importlib.util.spec_from_file_location("docs_hooks", ROOT / "docs" / "hooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _package_modules() -> set[str]:
    names = set()
    for path in (ROOT / "birl_jax").rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__main__":
            continue
        names.add(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def _referenced_modules() -> list[str]:
    return [m for page in API.glob("*.md") for m in re.findall(r"^::: ([\w.]+)", page.read_text(), re.M)]


def test_every_module_has_one_place_in_the_api_reference():
    referenced = _referenced_modules()
    assert sorted(set(referenced)) == sorted(_package_modules() | {"birl_jax"})
    twice = {m for m in referenced if referenced.count(m) > 1 and m != "birl_jax"}
    assert not twice, f"documented on two pages: {sorted(twice)}"


def test_every_page_is_in_the_navigation():
    nav = (ROOT / "mkdocs.yml").read_text()
    pages = [p.relative_to(ROOT / "docs").as_posix() for p in (ROOT / "docs").rglob("*.md")]
    missing = [p for p in pages if not re.search(rf"(: |- ){re.escape(p)}$", nav, re.M)]
    assert not missing and pages, missing
    for generated in ("index.md", "changelog.md"):  # the README and CHANGELOG.md, by docs/hooks.py
        assert f": {generated}" in nav


def test_the_home_page_links_are_rewritten_for_the_site():
    hooks = _hooks()
    page = hooks.root_page("README.md")
    assert "pip install -e" in page  # the quick start is the home page
    links = re.findall(r"\]\(([^)\s]+)\)", page)
    assert links and not [t for t in links if t.startswith("docs/")]
    for target in links:
        if not re.match(r"[a-z]+://|#", target):
            assert (ROOT / "docs" / target.split("#")[0]).exists() or target == "changelog.md", target
    rewrite = lambda text: hooks._LINK.sub(hooks.site_link, text)  # noqa: E731
    assert rewrite("see [the model](docs/model.md#5)") == "see [the model](model.md#5)"
    assert rewrite("![a figure](docs/figures/teach.png)") == "![a figure](figures/teach.png)"
    assert rewrite("[CHANGELOG.md](CHANGELOG.md)") == "[CHANGELOG.md](changelog.md)"
    assert rewrite("[the notebook](notebooks/a.ipynb)") == "the notebook (`notebooks/a.ipynb`)"
    assert rewrite("[`benchmarks/x.py`](benchmarks/x.py)") == "`benchmarks/x.py`"
    assert rewrite("[site](https://example.org/a.md)") == "[site](https://example.org/a.md)"
