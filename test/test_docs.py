"""The docs stay honest: every `rvt-ros` subcommand and `make` target they name exists, every flag of
a README command is one its command takes, every relative link resolves, README keeps its line
budget, the parameter table of docs/ros.md names real parameters, and nothing points outside the
repository."""
from __future__ import annotations

import re
import subprocess
import sys
from functools import cache
from pathlib import Path

import pytest

from rvt_ros.cli import COMMANDS

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
README_MAX_LINES = 250
#: The user's documents: README, docs/ (the experiment log's index, not its entries: they keep the
#: commands of their commit), and the model cards.
DOCS = [README, *sorted((REPO / "docs").glob("*.md")), REPO / "docs" / "experiments" / "README.md",
        *sorted((REPO / "checkpoints").glob("*/README.md"))]
#: Every markdown file whose links must resolve, the log's entries included.
ALL_MARKDOWN = [*DOCS, *sorted((REPO / "docs" / "experiments").glob("E*.md"))]
#: What no document or comment may point at: the machine this was written on, not the repository.
OUTSIDE = re.compile(r"\.\./shared\b|/work/|ARCHITECTURE\.md|rvt-paper\.tex")


def rel(path: Path) -> str:
    return str(path.relative_to(REPO))


def code_spans(text: str) -> list[str]:
    """The contents of the inline code spans and fenced blocks of a markdown text, one string each."""
    blocks = re.findall(r"```[^\n]*\n(.*?)```", text, flags=re.S)
    inline = re.findall(r"`([^`\n]+)`", re.sub(r"```.*?```", "", text, flags=re.S))
    return blocks + inline


def subcommands(span: str) -> list[str]:
    """The `rvt-ros` subcommands named in a code span, one- or two-word ("bench decision")."""
    return [" ".join(w for w in m.groups() if w) for m in re.finditer(r"\brvt-ros ([a-z][a-z-]*)(?: ([a-z][a-z_-]*))?", span)]


def known(words: str) -> bool:
    """A command, a command and its first argument, or a group of commands ("bench" of `rvt-ros bench NAME`)."""
    first = words.split(" ")[0]
    return words in COMMANDS or first in COMMANDS or (words == first and any(c.startswith(first + " ") for c in COMMANDS))


def test_readme_is_within_its_line_budget():
    lines = README.read_text().count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines (budget {README_MAX_LINES})"


@pytest.mark.parametrize("doc", DOCS, ids=rel)
def test_every_rvt_ros_subcommand_and_make_target_named_exists(doc):
    targets = set(re.findall(r"^([a-z][a-z-]*):", (REPO / "Makefile").read_text(), flags=re.M))
    bad = []
    for span in code_spans(doc.read_text()):
        bad += [f"rvt-ros {w}" for w in subcommands(span) if not known(w)]
        bad += [f"make {t}" for t in re.findall(r"(?:^|\s|`)make ([a-z][a-z-]*)", span) if t not in targets]
    assert not bad, f"{rel(doc)} names what does not exist: {sorted(set(bad))}"


def test_subcommands_are_read_from_code_spans():
    text = "Run `rvt-ros bench decision --samples 2` or\n```\nrvt-ros launch sim_demo\nmake demo\n```\n"
    spans = code_spans(text)
    assert [w for s in spans for w in subcommands(s)] == ["launch sim_demo", "bench decision"]
    assert not known("launch-all") and not known("bench-all") and known("bench decision") and known("launch sim_demo") and known("bench") and not known("bench foo")


@cache
def flags_of(command: str) -> str:
    """`rvt-ros COMMAND --help`, as text."""
    out = subprocess.run([sys.executable, "-m", "rvt_ros.cli", *command.split(), "--help"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def readme_commands() -> list[tuple[str, list[str]]]:
    """(subcommand, its --flags) of every `rvt-ros ...` line of README's code blocks (continuations joined)."""
    found = []
    for block in re.findall(r"```[^\n]*\n(.*?)```", README.read_text(), flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split("  #")[0]
            m = re.match(r"\s*rvt-ros ([a-z][a-z-]*)(?: ([a-z][a-z-]*))?", line)
            if m:
                words = m.group(1) if m.group(1) in COMMANDS else " ".join(w for w in m.groups() if w)
                found.append((words, re.findall(r"(?<![\w-])(--[a-z][a-z-]*)", line)))
    return found


def test_every_flag_of_a_readme_command_is_one_its_command_takes():
    commands = readme_commands()
    assert len(commands) >= 10
    bad = [f"rvt-ros {c} {f}" for c, flags in commands for f in flags if f not in flags_of(c)]
    assert not bad, f"README commands with flags their command does not take: {bad}"


@pytest.mark.parametrize("doc", ALL_MARKDOWN, ids=rel)
def test_every_relative_link_resolves_inside_the_repository(doc):
    bad = []
    for target in re.findall(r"\]\(([^)\s]+)\)", doc.read_text()):
        if re.match(r"[a-z]+://|mailto:|#", target):
            continue
        path = (doc.parent / target.split("#")[0]).resolve()
        if not path.exists() or not path.is_relative_to(REPO):
            bad.append(target)
    assert not bad, f"{rel(doc)}: links that do not resolve in the repository: {bad}"


def test_no_document_or_comment_refers_to_a_file_outside_the_repository():
    files = [*ALL_MARKDOWN, REPO / "Makefile", REPO / "setup.py", *REPO.glob("configs/*.yaml"),
             *(REPO / "rvt_ros").rglob("*.py"), *(REPO / "rvt_ros").rglob("*.yaml"), *(REPO / "test").glob("*.py")]
    bad = [f"{rel(f)}:{n}" for f in files if f != Path(__file__)
           for n, line in enumerate(f.read_text().splitlines(), 1) if OUTSIDE.search(line)]
    assert not bad, f"references to files outside the repository: {bad}"


def test_the_parameters_docs_ros_md_lists_are_the_nodes_own():
    nodes = REPO / "rvt_ros" / "ros" / "nodes"
    shared = "".join((nodes / f).read_text() for f in ("episode.py", "managed.py", "camera_topics.py"))  # what several nodes declare
    rows = re.findall(r"^\| `(\w+_node)` \| (.+) \|$", (REPO / "docs" / "ros.md").read_text(), flags=re.M)
    assert {node for node, _ in rows} >= {"sim_node", "camera_node", "fusion_node", "policy_node", "executor_node", "recorder_node"}
    bad = []
    for node, cell in rows:
        source = (nodes / f"{node}.py").read_text() + shared
        for name in re.findall(r"`([a-z][a-z_]+)`", re.sub(r"\([^)]*\)", "", cell)):
            if f'"{name}"' not in source:
                bad.append(f"{node}.{name}")
    assert not bad, f"docs/ros.md names parameters its nodes do not declare: {bad}"
