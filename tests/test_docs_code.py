"""Every code block of the manual runs as written.

- ``python`` blocks of README.md and every page under docs/ are executed in order, one namespace
  per page, in a scratch folder (docs/tutorial-own-model.md has its own test,
  tests/test_tutorial.py, which also checks its figure).
- Every ``hmhs ...`` command of a shell block is parsed by the real CLI (command path, option
  names, option types and choices, through click's own parser) without running it, so a page
  cannot name a flag that does not exist; the long campaigns they describe are not run here.
"""

from __future__ import annotations

import os
import re
import shlex
from pathlib import Path

import matplotlib
import pytest
import typer

from hmhs.cli import app
from tests.conftest import require_extra

matplotlib.use("Agg")

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md"]
OWN_TEST = {"tutorial-own-model.md"}
#: pages whose Python blocks need an optional engine: (module, extra)
NEEDS = {"gymnasium.md": ("highway_env", "gym"), "sumo.md": ("libsumo", "sumo"), "rss.md": ("ad_rss", "rss")}


def blocks(page: Path, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", page.read_text(encoding="utf-8"), flags=re.S)


PY_PAGES = [p for p in PAGES if blocks(p, "python") and p.name not in OWN_TEST]


@pytest.mark.parametrize("page", PY_PAGES, ids=lambda p: p.name)
def test_python_blocks_run(page: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    if page.name in NEEDS:
        require_extra(*NEEDS[page.name])
    monkeypatch.chdir(tmp_path)
    env: dict = {"__name__": "__docs__"}
    for code in blocks(page, "python"):
        exec(compile(code, str(page), "exec"), env)  # noqa: S102 - the project's own manual


def commands(page: Path) -> list[list[str]]:
    """The ``hmhs`` command lines of the page's shell blocks, as argument lists."""
    out = []
    for block in blocks(page, "(?:bash|sh|console)"):
        text = re.sub(r"\\\n\s*", " ", block)
        for line in text.splitlines():
            line = line.split(" #", 1)[0].strip().lstrip("$ ")
            for part in re.split(r"&&|;", line):
                words = shlex.split(part.strip())
                if words and words[0] == "hmhs":
                    out.append(words[1:])
    return out


SHELL = [(p, c) for p in PAGES for c in commands(p)]


def _parse(args: list[str]) -> str | None:
    """None if ``hmhs ARGS`` parses, else click's message (typer ships its own click, so the
    command and error classes are taken from the objects, not from the ``click`` package)."""
    cmd = typer.main.get_command(app)
    path = []
    while hasattr(cmd, "commands") and args and args[0] in cmd.commands:
        path.append(args[0])
        cmd = cmd.commands[args.pop(0)]
    if "--help" in args or "--version" in args:
        return None
    try:
        cmd.make_context(" ".join(["hmhs", *path]), list(args)).close()
    except Exception as exc:  # click's UsageError family: bad command, option, type or choice
        if hasattr(exc, "format_message"):
            return exc.format_message()
        raise
    return None


def test_every_page_has_commands_checked() -> None:
    assert len(SHELL) >= 20
    assert {p.name for p, _ in SHELL} >= {"README.md", "sumo.md", "campaigns.md"}


@pytest.mark.parametrize(("page", "args"), SHELL,
                         ids=[f"{p.name}:{' '.join(a)[:60]}" for p, a in SHELL])
def test_shell_commands_parse(page: Path, args: list[str]) -> None:
    os.environ.setdefault("COLUMNS", "120")
    error = _parse(list(args))
    assert error is None, f"{page.name}: hmhs {' '.join(args)}: {error}"


@pytest.mark.parametrize("args", [["evaluate", "intersection", "--episodez", "3"],
                                  ["run", "intersection", "--seed", "three"],
                                  ["sumo", "evaluate", "--no-such-flag"]])
def test_the_parse_check_catches_a_bad_command(args: list[str]) -> None:
    assert _parse(args)
