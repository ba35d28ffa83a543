"""The README is the way in: it starts with the two commands, and what it and docs/ point at exists."""

from __future__ import annotations

import re
import subprocess

from conftest import REPO

PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]


def code_blocks(text: str) -> list[str]:
    """The fenced code blocks of a markdown text, without their fences."""
    return re.findall(r"^```[a-z]*\n(.*?)^```", text, flags=re.M | re.S)


def test_readme_starts_with_the_two_commands():
    first = code_blocks((REPO / "README.md").read_text())[0].split("\n")
    assert [line.split("#")[0].strip() for line in first[:2]] == ["make demo", "make test"]


def test_every_linked_page_exists():
    assert len(PAGES) > 1, "docs/ holds no page"
    missing = []
    for page in PAGES:
        text = page.read_text()
        targets = re.findall(r"\]\(([^)#\s]+)[^)]*\)", text)
        targets += [t for t in re.findall(r"`(docs/[\w/.-]+\.md)`", text)]
        for target in targets:
            if "://" in target:
                continue
            base = REPO if target.startswith("docs/") else page.parent
            if not (base / target).exists():
                missing.append(f"{page.relative_to(REPO)}: {target}")
    assert not missing, "links to nothing:\n" + "\n".join(missing)


def test_readme_commands_are_cbc_commands():
    """Every `cbc X ...` (or `python3 tools/cbc X ...`) line of the README's code blocks names a
    command that `cbc --help` lists."""
    proc = subprocess.run(["cbc", "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    listed = set(re.findall(r"^  (\w+) ", proc.stdout.split("commands:")[1], flags=re.M))
    used = set()
    for block in code_blocks((REPO / "README.md").read_text()):
        used |= set(re.findall(r"^(?:python3 tools/)?cbc (\w+)", block, flags=re.M))
    assert used, "the README shows no cbc command"
    assert used <= listed, f"the README shows {sorted(used - listed)}, `cbc --help` lists {sorted(listed)}"
