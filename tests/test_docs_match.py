"""The README and the docs pages say what the code does: every ``hmhs`` command line in their
shell blocks names an existing command and existing options, and the README's Python block runs."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import typer

from hmhs.cli import app

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", text, flags=re.S)


def _command_lines() -> list[tuple[str, str]]:
    out = []
    for page in PAGES:
        for block in _blocks(page.read_text(encoding="utf-8"), "bash"):
            for line in block.splitlines():
                line = line.split(" #")[0].strip()
                for part in re.split(r"&&|\|\||;", line):
                    part = part.strip()
                    if part.startswith("hmhs "):
                        out.append((page.name, part))
    return out


COMMANDS = _command_lines()


def test_pages_have_commands():
    assert len(COMMANDS) >= 10 and any(p == "README.md" for p, _ in COMMANDS)


@pytest.mark.parametrize(("page", "line"), COMMANDS, ids=[f"{p}:{c}" for p, c in COMMANDS])
def test_documented_command_exists_with_its_options(page, line):
    tokens = [t.strip("[]") for t in shlex.split(line)[1:]]
    cmd = typer.main.get_command(app)  # typer may vendor its own click: duck-typed below
    path = []
    while tokens and hasattr(cmd, "commands") and tokens[0] in cmd.commands:
        path.append(tokens[0])
        cmd = cmd.commands[tokens.pop(0)]
    assert path or tokens[:1] == ["--version"], f"{page}: no such command in {line!r}"
    known = {o for p in cmd.params for o in (*p.opts, *p.secondary_opts)} | {"--help"}
    if hasattr(cmd, "commands"):  # options of a group callback (hmhs run --config)
        known |= {o for p in cmd.params for o in p.opts}
    for tok in tokens:
        if tok.startswith("--"):
            assert tok.split("=")[0] in known, f"{page}: {line!r}: {tok} is not an option of {path}"


def test_readme_python_block_runs(capsys):
    blocks = _blocks((ROOT / "README.md").read_text(encoding="utf-8"), "python")
    assert blocks
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {"__name__": "readme"})  # noqa: S102
    assert capsys.readouterr().out.strip()


def _references() -> list[tuple[str, str]]:
    refs = set()
    for page in PAGES:
        for name in re.findall(r"`(hmhs(?:\.[A-Za-z_]\w*)+)`", page.read_text(encoding="utf-8")):
            refs.add((page.name, name))
    return sorted(refs)


REFERENCES = _references()


@pytest.mark.parametrize(("page", "name"), REFERENCES, ids=[f"{p}:{n}" for p, n in REFERENCES])
def test_documented_python_names_exist(page, name):
    """A `hmhs.x.y` name in the docs is a module or an attribute of one (no stale paths)."""
    import importlib

    parts = name.split(".")
    obj, i = None, len(parts)
    while i > 0:
        try:
            obj = importlib.import_module(".".join(parts[:i]))
            break
        except ModuleNotFoundError as exc:
            if not (exc.name or "").startswith("hmhs"):
                pytest.skip(f"{name} needs {exc.name} (an optional engine)")
            i -= 1
    for attr in parts[i:]:
        assert hasattr(obj, attr), f"{page}: {name}: {'.'.join(parts[:i])} has no {attr!r}"
        obj = getattr(obj, attr)
