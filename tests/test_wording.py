"""The manual speaks of the product, not of the project's history or anybody's machine.

Scanned: every page under docs/, README.md, every docstring under src/hmhs and benchmarks/
(module, class, function; a benchmark's docstring is its --help) and the package data
(scenario files, SUMO networks). Refused: words of the project's own history (sessions, waves,
engineers, issue numbers, closing notes, "the lead") and absolute paths of a machine
(``/work/...``, ``/root/...``, ``/home/...``, ``C:\\...``). History belongs in git; a measured
result names its date, commit, command and machine instead.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "hmhs"

#: (name, pattern) pairs; case-insensitive, on word boundaries where it matters.
FORBIDDEN: tuple[tuple[str, str], ...] = (
    ("a session", r"\bsessions?\b"),
    ("a wave", r"\bwave[ -]?\d+\b"),
    ("engineers", r"\bengineers?\b"),
    ("an issue number", r"\bissues?[ -]?#?\d+"),
    ("the issue tracker", r"\b(?:the issue's|of the (?:[\w-]+ )?issue)\b"),
    ("a closing note", r"\bclosing notes?\b"),
    ("the lead", r"\bthe lead(?:'s)?\b(?! (?:vehicle|car|agent|time|of))"),
    ("a person of the project", r"\b(?:CEO|helper session|developer machine)\b"),
    ("project history", r"\b(?:landed|rebased|this branch|snapshot taken|the session's deadline)\b"),
    ("an absolute path", r"(?<![\w.])(?:/work|/root|/home|/Users|/mnt|/opt/[a-z]+)/[\w.-]+"),
    ("a Windows path", r"\b[A-Z]:\\\\[\w]"),
)
COMPILED = tuple((name, re.compile(pat, re.IGNORECASE if name != "a Windows path" else 0))
                 for name, pat in FORBIDDEN)


def _docstrings(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = getattr(node, "body", [])
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                out.append((body[0].lineno, body[0].value.value))
    return out


def texts() -> list[tuple[str, str]]:
    """(where, text) of everything a user reads: pages, docstrings, package data."""
    items: list[tuple[str, str]] = []
    for p in sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md"]:
        items.append((str(p.relative_to(ROOT)), p.read_text(encoding="utf-8")))
    for p in sorted(SRC.rglob("*.py")) + sorted((ROOT / "benchmarks").glob("*.py")):
        for line, doc in _docstrings(p):
            items.append((f"{p.relative_to(ROOT)}:{line} (docstring)", doc))
    for ext in ("*.toml", "*.xml"):
        for p in sorted(SRC.rglob(ext)):
            items.append((str(p.relative_to(ROOT)), p.read_text(encoding="utf-8")))
    return items


def findings(items: list[tuple[str, str]]) -> list[str]:
    found = []
    for where, text in items:
        for i, line in enumerate(text.splitlines(), 1):
            for name, rx in COMPILED:
                m = rx.search(line)
                if m:
                    found.append(f"{where} line {i}: {name} ({m.group(0)!r}): {line.strip()[:100]}")
    return found


def test_docs_docstrings_and_data_speak_of_the_product() -> None:
    found = findings(texts())
    assert not found, f"{len(found)} lines of project history or machine paths:\n" + "\n".join(found)


@pytest.mark.parametrize("line", [
    "The previous session's controller took 24.1 µs.",
    "Re-scored with the current code (wave 2, ...)",
    "shared by 8 engineers (load average 19)",
    "Issue 14's reproduction",
    "see /work/notes/issue-14.md",
    "<node-files value=\"/root/build/fourway.nod.xml\"/>",
    "resumed by the lead after the run",
    "(the final count is in the closing note)",
    "A 600-episode campaign with the landed code (commit cff65d2)",
])
def test_the_check_catches_history_and_paths(line: str) -> None:
    assert findings([("x", line)])


@pytest.mark.parametrize("line", [
    "libsumo runs one simulation per process: SumoSession starts it once.",
    "the lead vehicle brakes; the lead time of the estimator",
    "Measured 2026-12-24, commit 2727a69, `hmhs evaluate four-way`, 2-core x86-64, no GPU.",
    "a wave of braking",
    "the file runs/intersection/summary.json",
])
def test_the_check_leaves_product_words_alone(line: str) -> None:
    assert not findings([("x", line)])
