"""Bodies of ``hmhs evaluate`` and ``hmhs falsify`` (the typer wrappers live in ``hmhs.cli``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hmhs.errors import ConfigError, field_error

EXAMPLES: tuple[str, ...] = ("intersection",)


def _example(example: str) -> Any:
    if example not in EXAMPLES:
        raise field_error(ConfigError, "example", f"must be one of {list(EXAMPLES)}", example)
    from hmhs.examples.intersection import IntersectionParams

    return IntersectionParams()


def _echo(text: str) -> None:
    print(text, flush=True)


def evaluate(
    example: str,
    episodes: int,
    supervisor: str = "all",
    out: str | None = None,
    seed: int = 0,
    chunk_size: int = 5000,
    duration: float = 60.0,
    workers: int = 0,
    scheduler: str | None = None,
    disturbance_scale: float = 1.0,
    progress: bool = True,
    figures: bool = True,
) -> dict[str, Any]:
    """Run a Monte Carlo campaign, print the comparison table, write metrics.json and figures."""
    from hmhs.campaign.runner import CampaignSpec

    params = _example(example)
    spec = CampaignSpec(
        episodes=episodes, supervisors=supervisor, seed=seed, chunk_size=chunk_size,
        duration=duration, params=params, disturbance_scale=disturbance_scale,
    )
    return run_spec(spec, example, out=out, workers=workers, scheduler=scheduler,
                    progress=progress, figures=figures)


def run_spec(
    spec: Any,
    label: str,
    *,
    out: str | None = None,
    workers: int = 0,
    scheduler: str | None = None,
    progress: bool = True,
    figures: bool = True,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run a ``CampaignSpec``, print the table, write ``metrics.json`` (+ figures) to ``out``.

    The one body behind ``hmhs evaluate intersection`` and ``hmhs evaluate --config``; ``extra``
    entries are added to the metrics (e.g. the scenario file a campaign came from).
    """
    from hmhs.campaign import report
    from hmhs.campaign.runner import run_campaign

    where = "in process" if scheduler is None and workers == 0 else (
        f"scheduler {scheduler}" if scheduler else f"LocalCluster({workers} workers)")
    _echo(f"campaign ({label}): {spec.episodes} episodes x {spec.steps} steps, {spec.chunks} chunks "
          f"of {spec.chunk_size}, seed {spec.seed} (chunk i: SeedSequence({spec.seed}, "
          f"spawn_key=(i,))), {where}")
    result = run_campaign(spec, workers=workers, scheduler=scheduler, progress=progress)
    result.metrics.update(extra or {})
    rows = report.campaign_rows(result.metrics)
    report.print_table(rows, title=f"{label}: {spec.episodes} episodes, seed {spec.seed}, "
                                   f"d scale {spec.disturbance_scale:g}, {result.seconds:.1f} s")
    _echo("restrictiveness (mean |u-ud|, ascending): " + " < ".join(result.metrics["restrictiveness_order"]))
    if out is not None:
        target = Path(out)
        report.write_json(target / "metrics.json", result.metrics)
        written = [target / "metrics.json"]
        if figures:
            written += report.campaign_figures(result, target)
        _echo("wrote " + ", ".join(str(p) for p in written))
    return result.metrics


def falsify(
    example: str,
    supervisor: str = "all",
    out: str | None = None,
    seed: int = 0,
    corners: int = 1024,
    sobol: int = 2048,
    de_popsize: int = 8,
    de_maxiter: int = 20,
    horizon: float = 40.0,
    segments: int = 6,
    disturbance_scale: float = 1.0,
    negative_controls: bool = True,
    stop_at_first: bool = False,
) -> list[dict[str, Any]]:
    """Falsify each selected supervisor; with ``negative_controls`` also run the two controls.

    The controls are the driver alone (``none``) and every selected supervisor under a real
    disturbance bound enlarged to 1.5 d̄; both stop at their first collision.
    """
    from hmhs.campaign import report
    from hmhs.campaign.core import check_supervisors
    from hmhs.campaign.falsify import FalsificationSpec
    from hmhs.campaign.falsify import falsify as run

    params = _example(example)
    names = check_supervisors(supervisor)
    jobs: list[tuple[str, float, bool]] = [(n, disturbance_scale, stop_at_first) for n in names]
    if negative_controls:
        if ("none", disturbance_scale, stop_at_first) not in jobs:
            jobs.insert(0, ("none", 1.0, True))
        jobs += [(n, 1.5, True) for n in names if n != "none" and disturbance_scale != 1.5]
    _echo(f"falsification: seed {seed}, budget corners {corners} + sobol {sobol} + DE popsize "
          f"{de_popsize} x maxiter {de_maxiter}, horizon {horizon:g} s, {segments} segments")
    results: list[dict[str, Any]] = []
    for name, scale, stop in jobs:
        spec = FalsificationSpec(
            supervisor=name, disturbance_scale=scale, horizon=horizon, segments=segments,
            corners=corners, sobol=sobol, de_popsize=de_popsize, de_maxiter=de_maxiter, seed=seed,
            stop_at_first=stop, params=params,
        )
        results.append(run(spec).to_dict())
        r = results[-1]
        _echo(f"  {name} (d x{scale:g}): {r['evaluations']} evaluations, {r['collisions']} collisions, "
              f"best {r['best_objective']:.4g} m, {r['seconds']:.1f} s")
    report.print_table(report.falsification_rows(results), title=f"{example}: falsification, seed {seed}")
    if out is not None:
        target = Path(out)
        report.write_json(target / "falsification.json", {"seed": seed, "results": results})
        fig = report.falsification_figure(results, target)
        _echo(f"wrote {target / 'falsification.json'}, {fig}")
    return results
