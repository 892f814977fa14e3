"""The README (the quick start) and docs/ (the reference, built with MkDocs): links, anchors, the build, the length.

The checks read the Markdown sources the way GitHub shows them and MkDocs builds them: a link that works on one and
not the other fails here. Everything runs in a few seconds and needs no network.
"""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from functools import cache
from pathlib import Path

import pytest

from problems import ROOT

README = ROOT / "README.md"
DOCS = ROOT / "docs"
MKDOCS_YML = ROOT / "mkdocs.yml"
#: The quick start fits a screen or two: issue #31 asks for "at most about 150 lines".
README_MAX_LINES = 160

FENCE = re.compile(r"^(```|~~~)")
INLINE_CODE = re.compile(r"`+[^`]*`+")
LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.IGNORECASE)  # http:, https:, mailto:, ...


def pages() -> list[Path]:
    return [README, *sorted(DOCS.glob("*.md"))]


def text_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, text) of every line outside fenced code blocks."""
    out, fenced = [], False
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if FENCE.match(line.lstrip()):
            fenced = not fenced
            continue
        if not fenced:
            out.append((number, line))
    return out


def prose_lines(path: Path) -> list[tuple[int, str]]:
    """As :func:`text_lines`, with inline code blanked out (a link in backticks is no link)."""
    return [(number, INLINE_CODE.sub(lambda m: " " * len(m.group()), line)) for number, line in text_lines(path)]


def heading_text(raw: str) -> str:
    """A heading as the reader sees it: links reduced to their text, emphasis and code marks dropped."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", raw)
    return re.sub(r"[`*]+", "", text).strip()


def github_slug(text: str) -> str:
    """GitHub's anchor of a heading (github-slugger): lower case, punctuation dropped, each space a hyphen."""
    return re.sub(r"[^\w\- ]", "", text.lower()).replace(" ", "-")


@cache
def headings(path: Path) -> tuple[str, ...]:
    """The heading texts of a page, in order (lines outside code blocks only)."""
    found = []
    for _, line in text_lines(path):
        match = HEADING.match(line)
        if match:
            found.append(heading_text(match.group(2)))
    return tuple(found)


def anchors(path: Path) -> set[str]:
    """Every anchor GitHub gives the page's headings (a repeated heading gets -1, -2, ...)."""
    seen: dict[str, int] = {}
    out = set()
    for text in headings(path):
        slug = github_slug(text)
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def links(path: Path) -> list[tuple[int, str]]:
    """(line number, target) of every Markdown link and image of a page, outside code."""
    return [(number, m.group(1)) for number, line in prose_lines(path) for m in LINK.finditer(line)]


def relative_links():
    for page in pages():
        for number, target in links(page):
            if not EXTERNAL.match(target):
                yield page, number, target


def where(page: Path, number: int) -> str:
    return f"{page.relative_to(ROOT)}:{number}"


# --------------------------------------------------------------------------- links and anchors


def test_the_pages_are_there():
    assert README.exists() and MKDOCS_YML.exists()
    assert (DOCS / "index.md").exists(), "docs/index.md is the reference's home page"
    assert len(list(relative_links())) > 20, "the link checks found almost no links: is the link pattern right?"


def test_every_relative_link_points_at_a_file():
    broken = []
    for page, number, target in relative_links():
        path = target.split("#", 1)[0]
        if path and not (page.parent / path).resolve().exists():
            broken.append(f"{where(page, number)}: {target}")
    assert not broken, "links to files that do not exist:\n" + "\n".join(broken)


def test_every_anchor_points_at_a_heading():
    broken = []
    for page, number, target in relative_links():
        path, _, anchor = target.partition("#")
        if not anchor:
            continue
        file = (page.parent / path).resolve() if path else page
        if file.suffix != ".md" or not file.exists():
            continue  # the file check above reports it
        if anchor not in anchors(file):
            broken.append(f"{where(page, number)}: {target} (headings of {file.relative_to(ROOT)}: {sorted(anchors(file))})")
    assert not broken, "anchors that name no heading:\n" + "\n".join(broken)


def test_docs_link_only_inside_docs():
    """MkDocs builds docs/ alone: a link out of it (to the README, to results/) is broken on the site."""
    outside = [f"{where(page, number)}: {target}" for page, number, target in relative_links()
               if page.parent == DOCS and target.split("#", 1)[0]
               and DOCS.resolve() not in (page.parent / target.split("#", 1)[0]).resolve().parents]
    assert not outside, "docs/ pages linking outside docs/:\n" + "\n".join(outside)


def test_headings_have_the_same_anchor_on_github_and_in_mkdocs():
    """MkDocs (Python-Markdown's toc) and GitHub make anchors differently for some punctuation; a heading whose two
    anchors differ would break a link on one of them. Within a page each heading is unique (no -1 or _1 suffixes)."""
    toc = pytest.importorskip("markdown.extensions.toc", reason="markdown (installed with mkdocs) is not importable")
    differ, repeated = [], []
    for page in pages():
        slugs = [github_slug(text) for text in headings(page)]
        repeated += [f"{page.relative_to(ROOT)}: {s}" for s in sorted(set(slugs)) if slugs.count(s) > 1]
        differ += [f"{page.relative_to(ROOT)}: {text!r}: GitHub {github_slug(text)!r}, MkDocs {toc.slugify(text, '-')!r}"
                   for text in headings(page) if toc.slugify(text, "-") != github_slug(text)]
    assert not differ, "headings whose anchors differ:\n" + "\n".join(differ)
    assert not repeated, "repeated headings in one page:\n" + "\n".join(repeated)


# --------------------------------------------------------------------------- the MkDocs build


def test_every_page_is_in_the_nav():
    nav = set(re.findall(r"^\s*-\s*[^:\n]+:\s*(\S+\.md)\s*$", MKDOCS_YML.read_text(), re.M))
    on_disk = {p.name for p in DOCS.glob("*.md")}
    assert nav == on_disk, f"in the nav, not in docs/: {sorted(nav - on_disk)}; in docs/, not in the nav: {sorted(on_disk - nav)}"


def test_the_docs_build_strict(tmp_path):
    """`mkdocs build --strict`: a broken link or anchor, a page left out of the nav or a nav entry with no page fails."""
    if importlib.util.find_spec("mkdocs") is None:
        pytest.skip("mkdocs is not importable: pip install -e '.[test]' (or '.[docs]') installs it")
    site = tmp_path / "site"
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(MKDOCS_YML),
                           "--site-dir", str(site)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, f"mkdocs build --strict failed:\n{done.stdout}\n{done.stderr}"
    built = {p.stem for p in site.glob("*.html")}
    assert {p.stem for p in DOCS.glob("*.md")} <= built


# --------------------------------------------------------------------------- the README as a quick start


def test_the_readme_is_a_quick_start():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, (f"README.md has {len(lines)} lines, more than {README_MAX_LINES}: "
                                            "move reference material into docs/")
    assert "make run" in README.read_text() and "make test" in README.read_text(), "the README's two commands"


def test_the_readme_and_the_cli_reference_list_the_same_exit_codes():
    def codes(path: Path) -> list[str]:
        text = path.read_text(encoding="utf-8")
        table = text[text.index("| code | meaning |"):].split("\n\n", 1)[0]
        return re.findall(r"^\| ([\d, ]+) \|", table, re.M)

    assert codes(README) == codes(DOCS / "cli.md") == ["0", "1", "2", "3", "4", "130, 143"]


def test_the_key_table_is_the_schema(capsys):
    """docs/problem-files.md's key table is `maglev-opt keys --markdown`, verbatim."""
    from maglev_opt.cli.main import main

    text = (DOCS / "problem-files.md").read_text(encoding="utf-8")
    match = re.search(r"<!-- keys:begin -->\n(.*?)<!-- keys:end -->", text, re.S)
    assert match, "docs/problem-files.md lacks the <!-- keys:begin --> ... <!-- keys:end --> table"
    assert main(["keys", "--markdown"]) == 0
    assert match.group(1) == capsys.readouterr().out, \
        "docs/problem-files.md's key table is stale: replace it with `maglev-opt keys --markdown`"


def first_problem() -> str:
    found = re.findall(r"<!-- first-problem -->\s*```toml\n(.*?)```\s*<!-- /first-problem -->", README.read_text(encoding="utf-8"), re.S)
    assert len(found) == 1, "README.md needs one <!-- first-problem --> ```toml ... ``` <!-- /first-problem --> block"
    return found[0]


def test_the_readmes_first_problem_tunes_as_it_says(tmp_path, capsys):
    """The first problem file as printed: `tune` finds it optimal, and the closed form breaks Ms and the step's coil."""
    from maglev_opt.cli.main import main

    path = tmp_path / "first.toml"
    path.write_text(first_problem(), encoding="utf-8")
    assert main(["tune", str(path), "--json", "--quiet"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["status"] == "optimal"
    assert all(c["satisfied"] for c in result["constraints"])
    broken = {c["name"] for c in result["analytic_check"] if not c["satisfied"]}
    assert {"Ms", "peak coil current, step"} <= broken, broken
