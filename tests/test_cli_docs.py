"""The CLI says what its docs say: --version, help text not eaten by rich markup, --u-min > 0."""

from __future__ import annotations

import re

import click
import typer
from typer.testing import CliRunner

import hmhs
from hmhs.cli import app


def _commands(group: click.Command, path: tuple[str, ...] = ()):
    yield path, group
    for name, sub in getattr(group, "commands", {}).items():
        yield from _commands(sub, (*path, name))


def test_version():
    res = CliRunner().invoke(app, ["--version"])
    assert res.exit_code == 0
    assert res.output.strip() == f"hmhs {hmhs.__version__}"


def test_help_shows_every_bracketed_word():
    """Rich markup would eat ``[campaign]``-like words: every bracketed word of every option's
    help must appear in the rendered ``--help`` (escape it as ``\\\\[word]``)."""
    root = typer.main.get_command(app)
    checked = 0
    for path, cmd in _commands(root):
        out = CliRunner().invoke(app, [*path, "--help"], terminal_width=200).output
        flat = " ".join(re.sub(r"[│╭╮╰╯─]", " ", out).split())
        for p in cmd.params:
            for word in re.findall(r"\\?\[([A-Za-z_.]+)\]", getattr(p, "help", None) or ""):
                assert f"[{word}]" in flat, (path, p.name, word)
                checked += 1
    assert checked >= 1  # the --config help of evaluate names [campaign]


def test_u_min_must_be_positive(tmp_path):
    for bad in ("0", "-0.1", "1.5"):
        res = CliRunner().invoke(app, ["figure", "example3", "--out", str(tmp_path), "--u-min", bad])
        assert res.exit_code == 2, (bad, res.output)
        assert "--u-min: must be in (0, 1]" in res.output
    assert not any(tmp_path.iterdir())  # rejected before any work
