"""Bodies of ``hmhs init``, ``hmhs check`` and ``hmhs analyze`` (scenario files, Alg. 1 traces)."""

from __future__ import annotations

from typing import Any

from hmhs.app.output import output_file, write_file
from hmhs.errors import ConfigError, HmhsError, field_error

ANALYSES: tuple[str, ...] = ("example2",)


def init(path: str | None = None, *, example: str | None = None, force: bool = False) -> str:
    """Write a shipped scenario file (default: the paper's intersection, commented) to ``path``.

    ``path`` defaults to ``<example>.toml`` with ``--example`` and to ``scenario.toml`` without.
    Returns the line the CLI prints.
    """
    from hmhs import config

    if path is not None and not str(path).strip():
        raise field_error(ConfigError, "path", "must name a file", path)
    name = "intersection" if example is None else example
    source = config.example_path(name)  # checks the name: "must be one of [...]"
    target = output_file(path or (f"{name}.toml" if example is not None else "scenario.toml"),
                         force=force)
    write_file(target, source.read_bytes(), "path")
    return f"wrote {target} (shipped scenario {name!r}); check it with: hmhs check {target}"


def check(file: str) -> list[str]:
    """Validate a scenario file; the lines ``hmhs check`` prints (Def. 10, Thm. 3, Thm. 5)."""
    from hmhs import config

    model = config.load(file)
    _check_sizes(model)  # the caps ``hmhs run`` and ``hmhs evaluate`` apply, before they would
    if not isinstance(model, config.ScenarioModel):  # the Def. 10 / Thm. 5 report: two-agent files
        return _check_scene(model, file)
    report = config.check(model)
    lines = [f"{model.name}: valid scenario file ({file})"]
    lines += [f"  {line}" for line in report.lines()]
    if not report.ok:
        lines.append("  note: a premise of Thm. 5 is not established: the supervisor is safe but may be "
                     "conservative (weak equivalence, Prop. 4)")
    return lines


def _check_sizes(model: object) -> None:
    """The resource caps of ``run`` and ``evaluate`` (:mod:`hmhs.app.limits`) on a file's own
    settings: the run's steps and memory, the campaign's episodes, chunks, steps and delays."""
    from hmhs import config
    from hmhs.app import limits
    from hmhs.app.evaluate import campaign_spec

    m: Any = model
    steps = limits.check_steps("run.duration", float(m.spec.run.duration), m.dt)
    # ``hmhs run`` keeps 2 runs of a two-agent file's loop (x = p1, v1, p2, v2), 3 of a scene's
    two_agent = isinstance(m, config.ScenarioModel)
    states, runs = (4, 2) if two_agent else (2 * m.scene.n_agents + 2, 3)
    limits.check_run_memory("run.duration", steps, states, runs)
    limits.check_delays(m.measurement, m.dt, "measurement.")
    try:
        spec = campaign_spec(m)
    except HmhsError:
        return  # a campaign this file cannot run: ``hmhs evaluate`` says so itself
    limits.check_campaign(spec)


def _check_scene(model: object, file: str) -> list[str]:
    """``hmhs check`` of a scene file: what building the scene established."""
    import numpy as np

    scene = model.scene  # type: ignore[attr-defined]
    x0 = np.array(model.spec.run.initial_state)  # type: ignore[attr-defined]
    inside = bool(scene.capture_set(scene.initial_estimate).contains(x0[None, :])[0])
    lines = [f"{model.name}: valid scene file ({file})",  # type: ignore[attr-defined]
             f"  agents: {scene.n_agents} ({', '.join(a.name for a in scene.agents)}), "
             f"{len(scene.zones)} conflict zones, dt {scene.dt} s, plan family {scene.plan_family}",
             "  Def. 10 per agent (structure, (ii), reset, initial estimate, moving-average "
             "thresholds (i)): ok; the joint estimator is their product (docs/scene.md)",
             f"  run.initial_state in the capture set of the initial joint estimate: "
             f"{'yes: no input can guarantee safety from it' if inside else 'no: a safe start'}"]
    return lines


def analyze(example: str, json_output: bool = False) -> None:
    """Body of ``hmhs analyze example2``: print Alg. 1's trace on the instance (table or JSON)."""
    import json

    from hmhs.examples import example2

    if example not in ANALYSES:
        raise field_error(ConfigError, "example", f"must be one of {list(ANALYSES)}", example)
    data = example2.trace_dict(example2.analyze("fixed_point"))
    if json_output:
        print(json.dumps(data, indent=2, ensure_ascii=False))
        return
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(
        "Example 2: q̂1 = {a,b} ⇄ q̂2 = {a}, q̂2 ⊆ q̂1;  Bad = [0, 1] ∪ [3, 4];  "
        f"Thm. 3 premise holds: {data['terminates_by_theorem3']}"
    )
    table = Table(title="Alg. 1: S^{k+1} = G(S^k), S^0 = (∅, ∅)")
    table.add_column("k")
    names = list(data["capture_sets"])
    for name in names:
        table.add_column(f"S^k {name}")
    table.add_column("changed")
    for step in data["steps"]:
        table.add_row(str(step["k"]), *[step["sets"][n] for n in names], ", ".join(step["changed"]) or "none")
    console.print(table)
    k = data["iterations"]
    console.print(
        f"Fixed point reached after {k} steps (S^{k} = S^{k - 1})."
    )
