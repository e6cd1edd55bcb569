"""The README, the docs and the results index stay true to the program: every `robot-app` command they print
names a real command and real options, and every relative link reaches a file and a heading."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
import typer

from robot_app.cli import app

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", ROOT / "results" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def documented_commands(text: str) -> Iterator[str]:
    """`robot-app ...` lines of the shell blocks (continuations joined, comments cut) and of inline code."""
    for block in re.findall(r"```(?:bash|sh)?\n(.*?)```", text, re.S):
        for line in re.sub(r"\\\n\s*", " ", block).splitlines():
            line = line.split("  #")[0].strip()
            if line.startswith("robot-app "):
                yield line
    for inline in re.findall(r"`(robot-app [^`]+)`", text):
        yield inline.replace("\n", " ")


def resolve(words: list[str], group: typer.core.TyperGroup) -> tuple[list[str], object | None, list[str]]:
    """The command path the words name, the command (None: no such command), and the words after it."""
    command: object = group
    path: list[str] = []
    while hasattr(command, "commands") and words and not words[0].startswith("-"):
        if words[0] not in command.commands:
            return [*path, words[0]], None, words[1:]
        command = command.commands[words[0]]
        path.append(words[0])
        words = words[1:]
    return path, command, words


def problems(line: str, root: typer.core.TyperGroup) -> list[str]:
    """What in one documented line the program does not have; ``a | b`` lists alternatives of one command."""
    alternatives = line.replace("[", " ").replace("]", " ").split(" | ")
    found: list[str] = []
    parent: list[str] = []
    command_name = ""
    for i, alternative in enumerate(alternatives):
        words = alternative.split()[1:] if i == 0 else alternative.split()
        if i > 0 and words and not words[0].startswith("-"):
            words = parent + words  # a sibling of the first command
        elif i > 0:
            words = [*parent, command_name, *words]  # more options of the same command
        path, command, rest = resolve(words, root)
        if command is None:
            found.append(f"no command `{' '.join(['robot-app', *path])}`")
            continue
        parent, command_name = path[:-1], (path[-1] if path else "")
        if hasattr(command, "commands"):
            continue
        options = {"--help"} | {o for p in command.params for o in (*p.opts, *p.secondary_opts)}
        for word in rest:
            if word.startswith("--"):
                option = re.split(r"[=|,;:.)]", word)[0]
                if option not in options:
                    found.append(f"`robot-app {' '.join(path)}` has no option {option}")
    return found


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_documented_commands_exist(document: Path) -> None:
    root = typer.main.get_command(app)
    lines = list(documented_commands(document.read_text()))
    bad = {line[:100]: found for line in lines if (found := problems(line, root))}
    assert not bad, bad


def test_the_checker_sees_a_wrong_command() -> None:
    root = typer.main.get_command(app)
    assert problems("robot-app eval --policies heuristic --scenes 3", root) == []
    assert problems("robot-app replay runs/x [--summary | --web | --repair]", root) == []
    assert problems("robot-app calibrate board --out b.pdf | hand-eye [--auto]", root) == []
    assert problems("robot-app eval --no-such-option 3", root) == ["`robot-app eval` has no option --no-such-option"]
    assert problems("robot-app calibrate board | hand-eyes", root) == ["no command `robot-app calibrate hand-eyes`"]


def github_anchor(heading: str) -> str:
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def headings(path: Path) -> set[str]:
    return {github_anchor(h) for h in re.findall(r"^#+ (.*)$", path.read_text(), re.M)}


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(document: Path) -> None:
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)\)", document.read_text()):
        if re.match(r"[a-z]+:", target):
            continue
        path, _, anchor = target.partition("#")
        file = (document.parent / path).resolve() if path else document
        if not file.exists():
            broken.append(f"{target}: no such file")
        elif anchor and file.suffix == ".md" and anchor not in headings(file):
            broken.append(f"{target}: no such heading")
    assert not broken, broken
