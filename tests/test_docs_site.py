"""The docs site (mkdocs.yml, docs/): the nav names every page and only pages that exist,
every relative link between pages lands on a page, the generated reference pages keep
their markers, and every whole study file a page shows validates. Fast: no mkdocs build
(.ci/run builds the site with ``mkdocs build --strict``, which also checks anchors and
the reference generated from the code), and no mkdocs needed: .ci/run installs the docs'
requirements after the tests, so these read mkdocs.yml with PyYAML alone (which the test
extra brings, through distributed) and skip without it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
CONFIG = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
NOT_PAGES = ("hooks/",)  # mkdocs.yml's exclude_docs: the build's own code


def nav_files(nav) -> list[str]:
    """Every file the nav names, in order (external links left out)."""
    out: list[str] = []
    for item in nav:
        value = next(iter(item.values())) if isinstance(item, dict) else item
        if isinstance(value, list):
            out += nav_files(value)
        elif not re.match(r"\w+://", value):
            out.append(value)
    return out


def pages() -> list[str]:
    return sorted(
        p.relative_to(DOCS).as_posix()
        for p in DOCS.rglob("*.md")
        if not p.relative_to(DOCS).as_posix().startswith(NOT_PAGES)
    )


NAV = nav_files(CONFIG["nav"])


def test_the_nav_names_only_existing_pages_once():
    missing = [f for f in NAV if not (DOCS / f).is_file()]
    assert not missing, f"mkdocs.yml's nav names files that do not exist: {missing}"
    twice = sorted({f for f in NAV if NAV.count(f) > 1})
    assert not twice, f"named twice in the nav: {twice}"


def test_every_page_is_in_the_nav():
    left_out = [p for p in pages() if p not in NAV]
    assert not left_out, f"pages missing from mkdocs.yml's nav: {left_out}"


def test_the_excluded_folders_hold_no_pages_and_exist():
    excluded = [line.strip().strip("/") for line in CONFIG["exclude_docs"].splitlines() if line.strip()]
    for name in excluded:
        assert (DOCS / name).exists(), f"exclude_docs names {name}, which is not in docs/"
    assert all(f"{name}/" in NOT_PAGES or not (DOCS / name).is_dir() for name in excluded)


def test_the_build_hooks_exist():
    for hook in CONFIG["hooks"]:
        assert (ROOT / hook).is_file(), hook
    extensions = CONFIG["plugins"][1]["mkdocstrings"]["handlers"]["python"]["options"]["extensions"]
    for extension in extensions:
        assert (ROOT / extension.partition(":")[0]).is_file(), extension


LINK = re.compile(r"\]\(([^)\s]+?)(?:\s+\"[^\"]*\")?\)")


@pytest.mark.parametrize("page", pages())
def test_relative_links_land_on_files(page):
    text = (DOCS / page).read_text()
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # code blocks hold no links
    broken = []
    for target in LINK.findall(text):
        if re.match(r"\w+://|mailto:|#", target):
            continue
        path = target.partition("#")[0]
        if not (DOCS / page).parent.joinpath(path).resolve().exists():
            broken.append(target)
    assert not broken, f"{page}: links to files that do not exist: {broken}"


def test_generated_pages_keep_their_markers():
    import importlib.util

    spec = importlib.util.spec_from_file_location("docs_hooks_generated", DOCS / "hooks" / "generated.py")
    assert spec is not None and spec.loader is not None
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    assert hooks.CLI_MARKER in (DOCS / "reference" / "cli.md").read_text()
    assert hooks.COMPONENTS_MARKER in (DOCS / "reference" / "components.md").read_text()


def test_the_decisions_index_links_every_topic_page():
    index = (DOCS / "decisions.md").read_text()
    for topic in sorted((DOCS / "decisions").glob("*.md")):
        assert f"(decisions/{topic.name}" in index, f"docs/decisions.md does not link {topic.name}"


def study_blocks() -> list[tuple[str, str]]:
    """Every TOML block of a page that is a whole study file (a name and runs)."""
    out = []
    for page in pages():
        for block in re.findall(r"```toml\n(.*?)```", (DOCS / page).read_text(), re.S):
            if re.search(r"^name = ", block, re.M) and "[[runs]]" in block:
                out.append((page, block))
    return out


@pytest.mark.parametrize("page, block", study_blocks(), ids=[p for p, _ in study_blocks()])
def test_study_files_shown_in_the_docs_validate(page, block, tmp_path):
    from callosum.framework.study import load_study

    path = tmp_path / "study.toml"
    path.write_text(block)
    study = load_study(path)
    assert study.runs, f"{page}: the study shown has no runs"
