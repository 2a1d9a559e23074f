"""The house's layering rules, checked on the sources.

- No private name crosses a module: nothing imports ``_name`` from another hmhs module, and
  nothing reads ``module._name`` of an imported hmhs module. (A name one module shares with
  another is public there, documented and kept stable.)
- No import circle between modules, and no module imports a higher tier.
- No module is longer than ``MAX_MODULE_LINES``.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def _module(path: Path, root: Path = SRC) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def private_crossings(root: Path = SRC) -> list[str]:
    """Each ``from hmhs.x import _y`` and ``alias._y`` (alias an hmhs module) between modules."""
    found = []
    for path in sorted((root / "hmhs").rglob("*.py")):
        here = _module(path, root)
        tree = ast.parse(path.read_text(encoding="utf-8"))
        aliases: dict[str, str] = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("hmhs"):
                for a in node.names:
                    if a.name.startswith("_") and not a.name.startswith("__") and node.module != here:
                        found.append(f"{path.relative_to(root)}:{node.lineno}: from {node.module} "
                                     f"import {a.name}")
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.startswith("hmhs"):
                        aliases[a.asname or a.name.split(".")[0]] = a.name
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                    and not node.attr.startswith("__") and isinstance(node.value, ast.Name)
                    and node.value.id in aliases and aliases[node.value.id] != here):
                found.append(f"{path.relative_to(root)}:{node.lineno}: {node.value.id}.{node.attr}")
    return found


def test_no_private_name_crosses_a_module():
    found = private_crossings()
    assert not found, "private names used across modules:\n" + "\n".join(found)


def test_the_check_sees_both_forms(tmp_path):
    pkg = tmp_path / "hmhs"
    pkg.mkdir()
    (pkg / "a.py").write_text("def _helper():\n    return 1\n")
    (pkg / "b.py").write_text("from hmhs.a import _helper\nfrom hmhs import a as mod\nx = mod._helper()\n")
    found = private_crossings(tmp_path)
    assert len(found) == 2 and "from hmhs.a import _helper" in found[0] and "mod._helper" in found[1]


def import_graph(root: Path = SRC) -> dict[str, set[str]]:
    """Module -> hmhs modules it imports (module level or inside functions)."""
    mods = {_module(p, root): p for p in (root / "hmhs").rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names: list[str] = []
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("hmhs"):
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            graph[m] |= {t for t in names if t in mods and t != m}
    return graph


def test_no_import_circle_between_modules():
    """A circle (core imports episodes, episodes imports core) means neither is below the other.
    Packages re-exporting their submodules (``hmhs``, ``hmhs.pre.grid`` ...) are not circles."""
    import networkx as nx

    graph = import_graph()
    g = nx.DiGraph([(a, b) for a, bs in graph.items() for b in bs
                    if not (b.startswith(a + ".") or a.startswith(b + "."))])
    cycles = [c for c in nx.simple_cycles(g) if len(c) <= 6]
    assert not cycles, f"import circles: {cycles}"


#: The house's tiers, lowest first: a module imports only modules of its own tier or below
#: (docs/architecture.md). The core is every module not named here; ``hmhs.provenance`` (a record
#: of a run's specification, built on the campaign store) sits with the campaigns; the shipped
#: models (examples, scenes) are leaves only the application layer (and tests, benchmarks) import.
TIERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("campaign", ("hmhs.campaign", "hmhs.provenance")),
    ("integrations and files", ("hmhs.integrations", "hmhs.config")),
    ("shipped models", ("hmhs.examples", "hmhs.scenes")),
    ("application", ("hmhs.app", "hmhs.cli", "hmhs.__main__")),
)


def tier(module: str) -> int:
    """0 for the core, then the index in :data:`TIERS` plus one."""
    for rank, (_, prefixes) in enumerate(TIERS, start=1):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return rank
    return 0


def upward_imports(root: Path = SRC) -> list[str]:
    """Each import of a module of a higher tier. ``hmhs`` itself (the package's lazy re-exports of
    the public API) is not a module of any tier, and importing it names no tier."""
    found = []
    for a, targets in import_graph(root).items():
        if a == "hmhs":
            continue
        for b in sorted(targets):
            if b != "hmhs" and tier(b) > tier(a):
                found.append(f"{a} ({TIERS[tier(a) - 1][0] if tier(a) else 'core'}) imports {b} "
                             f"({TIERS[tier(b) - 1][0]})")
    return found


def test_no_module_imports_a_higher_tier():
    found = upward_imports()
    assert not found, "upward imports:\n" + "\n".join(found)


def test_the_tier_check_sees_an_upward_import(tmp_path):
    pkg = tmp_path / "hmhs"
    (pkg / "campaign").mkdir(parents=True)
    (pkg / "examples").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "campaign" / "__init__.py").write_text("")
    (pkg / "examples" / "__init__.py").write_text("")
    (pkg / "examples" / "paper.py").write_text("X = 1\n")
    (pkg / "sets.py").write_text("def f():\n    from hmhs.campaign import runner\n")
    (pkg / "campaign" / "runner.py").write_text("from hmhs.examples.paper import X\n")
    found = set(upward_imports(tmp_path))
    assert found == {"hmhs.sets (core) imports hmhs.campaign (campaign)",
                     "hmhs.sets (core) imports hmhs.campaign.runner (campaign)",
                     "hmhs.campaign.runner (campaign) imports hmhs.examples.paper (shipped models)"}


#: issue "One world": no module above this many lines (a larger one is split by concern)
MAX_MODULE_LINES = 800


def module_sizes(root: Path = SRC) -> dict[str, int]:
    """Lines of every hmhs module."""
    return {str(p.relative_to(root)): len(p.read_text(encoding="utf-8").splitlines())
            for p in sorted((root / "hmhs").rglob("*.py"))}


def test_no_module_is_larger_than_the_limit():
    big = {k: n for k, n in module_sizes().items() if n > MAX_MODULE_LINES}
    assert not big, big


def test_the_size_check_sees_a_large_module(tmp_path):
    (tmp_path / "hmhs").mkdir()
    (tmp_path / "hmhs" / "big.py").write_text("x = 1\n" * (MAX_MODULE_LINES + 1))
    (tmp_path / "hmhs" / "small.py").write_text("x = 1\n")
    sizes = module_sizes(tmp_path)
    assert sizes["hmhs/big.py"] == MAX_MODULE_LINES + 1 and sizes["hmhs/small.py"] == 1
