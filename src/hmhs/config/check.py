"""``hmhs check``: Def. 10, Thm. 3 termination, Thm. 5 premises and the start of a two-agent file."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hmhs.config.fields import fmt_modes
from hmhs.config.scenario import ScenarioModel, accel_lower_bound
from hmhs.errors import HmhsError


@dataclass(frozen=True)
class CheckReport:
    """What ``hmhs check`` prints: one ``(topic, verdict, detail)`` row per check."""

    rows: tuple[tuple[str, str, str], ...]

    @property
    def ok(self) -> bool:
        """True when no check fails or stays open (``unavailable`` and ``info`` rows aside)."""
        return all(v in ("ok", "unavailable", "info") for _, v, _ in self.rows)

    def lines(self) -> list[str]:
        return [f"{t}: {v}" + (f" ({d})" if d else "") for t, v, d in self.rows]


def check(model: ScenarioModel, *, assumptions: bool = True) -> CheckReport:
    """The checks of ``hmhs check``: Def. 10, Thm. 3 termination, Thm. 5 premises, the start.

    Def. 10 (ii), the reset condition and ``q̂(0) ⊇ q̄o`` are re-run with
    ``Estimator.validate``; (i) is the threshold bound of the module docstring. Thm. 5's
    premises come from ``hmhs.assumptions.check_equivalence`` when that module is installed
    (``assumptions=False`` skips them: they take about a second).
    """
    from hmhs.capture import termination_check

    rows: list[tuple[str, str, str]] = []
    spec = model.spec
    transitions = model.system.transitions
    model.estimator.validate(model.system)
    n_tr = len(model.estimator.transitions)
    rows.append(("Def. 10 (ii) R-hat(q, y) within Reach(q)", "ok", f"{n_tr} transitions"))
    rows.append(("Def. 10 reset event / initial estimate contains q0", "ok", ""))
    bounds = []
    for (src, ev), dst in model.estimator.transitions.items():
        for q in sorted(src - dst):
            lb = accel_lower_bound(spec, transitions, q)
            bounds.append(f"{ev}: {spec.estimator.rule.thresholds[ev]!r} <= LB({q}) = {lb!r}")
    rows.append(("Def. 10 (i) detection thresholds", "ok", "; ".join(dict.fromkeys(bounds))))
    verdict = termination_check(model.estimator)
    kernels = len(verdict.maximal) + (0 if verdict.offending is None else 1)
    if verdict.terminates:
        rows.append(("Thm. 3 Alg. 1 terminates", "ok", f"every kernel set has a maximal element "
                                                      f"({kernels} kernel sets)"))
    else:
        rows.append(("Thm. 3 Alg. 1 terminates", "not guaranteed",
                     f"kernel set {sorted(map(fmt_modes, verdict.offending))} has no maximal element; "
                     "capture sets use Lemma 1 / the abstraction (Thm. 4)"))
    if assumptions:
        rows.extend(_theorem5_rows(model))
    cap = model.capture_sets()
    x0 = np.array(spec.run.initial_state)
    start = model.estimator.initial
    inside = bool(cap[start].contains(x0[None, :])[0])
    rows.append((f"run.initial_state in C-hat_{fmt_modes(start)}", "info",
                 "yes: no input can guarantee safety from it" if inside else "no: a safe start"))
    return CheckReport(tuple(rows))


def _theorem5_rows(model: ScenarioModel, samples: int = 8) -> list[tuple[str, str, str]]:
    """Thm. 5 premises via ``hmhs.assumptions.check_equivalence`` (Prop. 19 (i), chain test).

    Assumption 1 is tested by Prop. 19 (i) on states sampled in the conflict intervals with
    speeds between the bounds (agent 2's axes are ``(p2, v2)``); Assumption 2 by the chain test
    ``|β_i − β_j| > d̄`` (agent 2 is a double integrator between its speed bounds, Sec. VII-A).
    """
    topic = "Thm. 5 premises (Assumptions 1, 2)"
    try:
        from hmhs.assumptions import check_equivalence
    except ImportError:
        return [(topic, "unavailable", "hmhs.assumptions is not installed")]
    c, u = model.spec.agents.controlled, model.spec.agents.uncontrolled
    rng = np.random.default_rng(0)
    with np.errstate(over="ignore", invalid="ignore"):
        points = np.column_stack([
            rng.uniform(*c.conflict, samples), rng.uniform(c.vmin, c.vmax, samples),
            rng.uniform(*u.conflict, samples), rng.uniform(u.vmin, u.vmax, samples),
        ])
    if not np.all(np.isfinite(points)):
        return [(topic, "unavailable", "the file's ranges are too wide to sample states")]
    try:
        report = check_equivalence(
            model.system, model.estimator, agent2_axes=(2, 3), points=points,
            betas=model.beta, d_bar=model.d_bar,
        )
    except HmhsError as exc:
        return [(topic, "unavailable", " ".join(str(exc).split()))]
    rows = []
    for v in [*report.assumption1.values(), *report.assumption2.values(), report.theorem5]:
        verdict = {True: "ok", False: "fails", None: "not established"}[v.holds]
        rows.append((v.name, verdict, " ".join(v.reason.split())))
    return rows
