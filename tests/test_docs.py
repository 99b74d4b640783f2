"""The documentation: the README stays a short entry point whose links resolve, the command reference is
what the commands' `--help` prints, and no page tells the story of the project's making. (`make test` also
builds the site with `mkdocs build --strict`, which fails on a broken link or a missing page.)"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
TWO_COMMANDS = """```bash
make demo   # creates .venv, installs ombrl, runs the quick end-to-end pipeline, writes runs/demo/report.md
make test   # creates .venv, installs ombrl with test extras, runs lint (ruff) and the test suite
```"""
PAGES = ["index.md", "getting-started.md", "concepts.md", "experiments/study.md",
         "experiments/calibration.md", "experiments/stable.md", "experiments/learning-check.md",
         "benchmarks.md", "datasets.md",
         "reliability.md", "reference/cli.md", "reference/api.md", "development.md"]
"""The pages a user looks for; mkdocs.yml's nav names them all."""
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)|<img[^>]*\bsrc=\"([^\"]+)\"")


def _targets(text: str) -> list[str]:
    """Every link and image target of a Markdown text, code blocks left out."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    return [a or b for a, b in LINK.findall(text)]


def _broken(md: Path) -> list[str]:
    broken = []
    for target in _targets(md.read_text()):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue  # a URL or an anchor in the same page
        path = target.split("#")[0]
        if not (md.parent / path).exists():
            broken.append(target)
    return broken


def test_the_readme_starts_with_the_two_commands():
    assert README.read_text().startswith("# ombrl\n\n" + TWO_COMMANDS + "\n")


def test_the_readme_is_short():
    n = len(README.read_text().splitlines())
    assert n <= 250, f"README.md has {n} lines: move the detail into docs/"


@pytest.mark.parametrize("md", ["README.md", "results/README.md"])
def test_relative_links_and_images_resolve(md):
    assert _broken(ROOT / md) == [], f"{md} links to files that do not exist"


def test_the_link_check_catches_a_missing_file(tmp_path):
    (tmp_path / "here.png").write_bytes(b"")
    md = tmp_path / "page.md"
    md.write_text("![a](here.png) [b](gone.md#x) <img src=\"gone.png\"> [c](https://x.org) [d](#top)\n"
                  "```\n[e](inside-code.md)\n```\n")
    assert _broken(md) == ["gone.md#x", "gone.png"]


def test_every_page_exists_and_is_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in PAGES:
        assert (ROOT / "docs" / page).is_file(), page
        in_nav = re.search(rf"(^|\s){re.escape(page)}\s*$", nav, flags=re.M)
        assert in_nav, f"{page} is not in mkdocs.yml's nav"


def test_the_command_reference_is_current():
    proc = subprocess.run([sys.executable, "docs/gen_cli_reference.py", "--check"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:] + "\nrun `python docs/gen_cli_reference.py`"


STORY = re.compile(r"\bsessions?\b|\bwork periods?\b|\bCI (pause|run)s?\b|\bissue \d+|\bissue \"|"
                   r"\bthe issue'?s?\b|\binterrupted machines?\b", re.I)
"""How a sentence about the project's own making reads (when work stopped, pauses for CI, issue numbers)."""


def test_no_page_tells_the_story_of_its_making():
    pages = [README, ROOT / "results" / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    found = [f"{p.relative_to(ROOT)}:{i}: {line.strip()}" for p in pages
             for i, line in enumerate(p.read_text().splitlines(), 1) if STORY.search(line)]
    assert found == [], "\n".join(found)
