"""The documentation site builds with no warning, and every link into it from the code lands.

The site is built once, strictly (``mkdocs build --strict``: a broken link, a missing anchor,
a page left out of the nav or a reference the API pages cannot resolve fails the build), into
a temporary folder. Code comments and messages point into the docs as
``docs/<page>.md#<anchor>``; each such link must name a page that exists and an anchor the built
page has, so a heading renamed in the docs cannot leave a comment pointing nowhere.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
CODE_DIRS = ("bench", "problems", "generators", "refiners", "benchmarks", "examples", "tests")
CODE_SUFFIXES = {".py", ".sh", ".toml"}
# docs/measurements/models.md#recipe, as a comment or a message writes it
DOCS_LINK = re.compile(r"docs/((?:[\w.-]+/)*[\w.-]+\.md)(?:#([\w-]+))?")
BUILD_TIMEOUT_S = 600
BUILTIN_PACKAGES = {"problems", "generators", "refiners"}


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("site")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                           str(out)], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=BUILD_TIMEOUT_S)
    warnings = [line for line in done.stderr.splitlines()
                if line.startswith(("WARNING", "ERROR"))]
    assert done.returncode == 0 and not warnings, "\n".join(warnings) or done.stderr[-3000:]
    return out


class _Ids(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.ids: set[str] = set()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.ids.update(value for key, value in attrs if key == "id" and value)


def _page_ids(site: Path, page: str) -> set[str]:
    """The element ids of the built page of docs/``page`` (directory URLs: a/b.md -> a/b/)."""
    stem = page.removesuffix(".md")
    built = site / ("index.html" if stem == "index" else
                    Path(stem.removesuffix("/index")) / "index.html")
    parser = _Ids()
    parser.feed(built.read_text(encoding="utf-8"))
    return parser.ids


def _links_in_code() -> list[tuple[str, str, str | None]]:
    found = []
    for folder in CODE_DIRS:
        for path in sorted((REPO / folder).rglob("*")):
            if path.suffix in CODE_SUFFIXES and path.is_file() and "build" not in path.parts:
                for match in DOCS_LINK.finditer(path.read_text(encoding="utf-8")):
                    found.append((str(path.relative_to(REPO)), match[1], match[2]))
    return found


def test_the_site_builds_strictly_with_every_page_in_the_nav(site: Path) -> None:
    pages = sorted(p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md"))
    assert pages, "no docs pages"
    for page in pages:
        assert _page_ids(site, page), f"docs/{page} was not built"


def test_every_docs_link_from_the_code_resolves(site: Path) -> None:
    links = _links_in_code()
    assert len(links) >= 10, "the code's comments should point into the docs"
    broken = []
    for where, page, anchor in links:
        if not (DOCS / page).is_file():
            broken.append(f"{where}: docs/{page} does not exist")
        elif anchor and anchor not in _page_ids(site, page):
            broken.append(f"{where}: docs/{page} has no anchor #{anchor}")
    assert not broken, "\n".join(broken)


def test_no_code_points_to_a_readme_section() -> None:
    """The README is a door: code comments cite a docs page and anchor, not a README section
    (those are not headings and cannot be linked)."""
    quoted = re.compile(r"README\W{0,3}[\"'(]")
    offenders = [f"{where}" for folder in CODE_DIRS
                 for path in sorted((REPO / folder).rglob("*"))
                 if path.suffix in CODE_SUFFIXES and path.is_file()
                 for where in [str(path.relative_to(REPO))]
                 if quoted.search(path.read_text(encoding="utf-8"))]
    assert not offenders, offenders


def test_the_generated_reference_lists_every_builtin_plugin_and_command(site: Path) -> None:
    from bench.cli.main import build_parser
    from bench.registry import names, plugin_class

    settings = (site / "reference" / "settings" / "index.html").read_text(encoding="utf-8")
    for kind in ("problem", "generator", "refiner"):
        for name in names(kind):
            if plugin_class(kind, name).__module__.split(".")[0] not in BUILTIN_PACKAGES:
                continue  # a third-party plugin installed beside trajbench
            assert f'id="{name}"' in settings or f'id="{name.replace("_", "-")}"' in settings, \
                f"{kind} {name} missing from the settings reference"
    assert "time_limit_s" in settings and "violation_relax" in settings
    cli = _page_ids(site, "reference/cli.md")
    commands = next(a for a in build_parser()._actions if hasattr(a, "choices") and a.choices)
    for command in commands.choices:
        assert f"bench-{command}" in cli, f"bench {command} missing from the CLI reference"
