"""The docs as reference (README.md, docs/*.md): every result file they name under ``bench/results/``
exists, and every relative link resolves, to a file and, with ``#anchor``, to one of its headings."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]

FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
INLINE_CODE = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"!?\[[^\]\n]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
RESULT = re.compile(r"bench/results/[A-Za-z0-9_.{},*-]*")
HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$", re.M)


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation removed, spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip().lower())  # a link: its text
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """Every anchor of a Markdown page's headings (a repeated heading gets -1, -2, … as on GitHub)."""
    seen: dict[str, int] = {}
    out: set[str] = set()
    for h in HEADING.findall(FENCE.sub("", page.read_text(encoding="utf-8"))):
        s = slug(h)
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def problems(text: str, base: Path, repo: Path = REPO) -> list[str]:
    """What is wrong in one page's text whose links are relative to ``base``: result files under
    ``bench/results/`` that do not exist, relative links to a missing file or heading."""
    bad: list[str] = []
    for m in RESULT.finditer(text):
        name = m.group(0).rstrip(".,")
        if any(c in name for c in "{},*"):
            bad.append(f"{name}: a pattern, not a file name")
        elif not (repo / name).exists():
            bad.append(f"{name}: no such result file")
    prose = INLINE_CODE.sub("", FENCE.sub("", text))
    for target in LINK.findall(prose):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        if not path:  # an anchor of the page itself: page_problems
            continue
        dest = (base / path).resolve()
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{target}: no such heading")
    return bad


def page_problems(page: Path) -> list[str]:
    """:func:`problems` of a page in the repository, with the anchors of the page itself for ``#x``."""
    text = page.read_text(encoding="utf-8")
    out = problems(text, page.parent)
    for anchor in re.findall(r"\]\(#([^)\s]+)\)", INLINE_CODE.sub("", FENCE.sub("", text))):
        if anchor not in anchors(page):
            out.append(f"#{anchor}: no such heading")
    return out


def test_every_result_file_and_relative_link_in_the_docs_exists() -> None:
    assert len(PAGES) > 5
    found = {p.relative_to(REPO).as_posix(): page_problems(p) for p in PAGES}
    assert {k: v for k, v in found.items() if v} == {}


def test_the_docs_name_result_files() -> None:
    """The benchmark figures name their source: the pages cite result files that the check above can
    see (if they named none, it would pass on anything)."""
    named = {m.group(0) for p in PAGES for m in RESULT.finditer(p.read_text(encoding="utf-8"))}
    assert {"bench/results/sim.json", "bench/results/relay_hop.json", "bench/results/dashboard.json"} <= named
    assert any(n.startswith("bench/results/rig_1000hz") for n in named)


def test_a_planted_broken_link_or_missing_result_is_caught(tmp_path: Path) -> None:
    live = REPO / "docs" / "live.md"
    text = live.read_text(encoding="utf-8")
    assert problems(text, live.parent) == []
    planted = {
        "[the relay](relay.md)": "relay.md: no such file",
        "[see](contract.md#no-such-section)": "contract.md#no-such-section: no such heading",
        "![pic](img/missing.png)": "img/missing.png: no such file",
        "[up](../READ_ME.md)": "../READ_ME.md: no such file",
        "(`bench/results/rig_1000hz_gone.json`)": "bench/results/rig_1000hz_gone.json: no such result file",
        "`bench/results/rig_*.json`": "bench/results/rig_*.json: a pattern, not a file name",
    }
    for snippet, why in planted.items():
        assert problems(text + f"\nSee {snippet}.\n", live.parent) == [why], snippet
    # a link inside code is not a link
    assert problems(text + "\n`[x](nowhere.md)`\n\n```\n[x](nowhere.md)\n```\n", live.parent) == []
    # an anchor of the page itself
    page = tmp_path / "page.md"
    page.write_text("# Title\n\n## A section (`x.py`)\n\n[ok](#a-section-xpy) [bad](#b)\n", encoding="utf-8")
    assert page_problems(page) == ["#b: no such heading"]


def test_slugs_follow_github() -> None:
    assert slug("Rig time (`shared/runtime/epoch.py`)") == "rig-time-sharedruntimeepochpy"
    assert slug("Differences from `teleop sim`") == "differences-from-teleop-sim"
    assert slug("Topics ([design.md](design.md) §5)") == "topics-designmd-5"
    assert slug("6. Scenario file (TOML) — one file drives it") == "6-scenario-file-toml--one-file-drives-it"
