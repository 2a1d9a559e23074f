"""CLI tests for ``hmhs analyze``: the trace printed, and one-line errors with exit status 2."""

from __future__ import annotations

import json
import subprocess
import sys


def run(*args):
    return subprocess.run(
        [sys.executable, "-c", "from hmhs.cli import main; main()", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_analyze_example2_json_shows_three_steps():
    out = run("analyze", "example2", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["iterations"] == 3
    assert data["steps"][-1]["changed"] == []
    assert data["capture_sets"]["{a}"] == data["capture_sets"]["{a,b}"] == "(-inf, 4]"
    assert data["steps"][0]["sets"]["{a}"] == "[0, 1] ∪ [3, 4]"


def test_analyze_table_output():
    out = run("analyze", "example2")
    assert out.returncode == 0, out.stderr
    assert "Fixed point reached after 3 steps" in out.stdout


def test_unknown_example_is_one_line_exit_2():
    out = run("analyze", "example9")
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "example" in out.stderr
    out = run("analyze", "--bogus")
    assert out.returncode == 2 and out.stderr.strip().count("\n") == 0
