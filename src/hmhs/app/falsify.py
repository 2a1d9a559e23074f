"""Body of ``hmhs falsify``: collision search per supervisor plus the negative controls."""

from __future__ import annotations

from typing import Any

from hmhs.app import limits
from hmhs.app.evaluate import default_out, echo
from hmhs.app.output import output_folder
from hmhs.app.runs import open_chunks, record_run, recorded
from hmhs.errors import ConfigError, field_error

EXAMPLES: tuple[str, ...] = ("intersection", "four-way")


@recorded("falsify")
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
    measurement: Any = None,
    resume: bool = False,
    overwrite: bool = False,
    is_file: bool = False,
) -> list[dict[str, Any]]:
    """Falsify each selected supervisor; with ``negative_controls`` also run the two controls.

    The controls are the driver alone (``none``) and every selected supervisor under a real
    disturbance bound enlarged to 1.5 d̄ (scenes: the supervisor ignoring one agent,
    ``ignore:<agent>``, for every agent of a scene of several agents); they stop at their first
    collision. Every search
    specification and the output folder (default ``runs/<example>/falsify``) are checked before
    the first search starts. With ``measurement`` (``hmhs.measurement.ErrorSetting``) every
    search senses through it; the controls then add each supervisor with the same errors but
    ignoring them (docs/noise.md), which must collide. Each search stores its evaluated batches in
    ``OUT/chunks/job<k>-<supervisor>-x<scale>`` as they finish; ``resume`` replays the stored batches
    and continues (same candidates, same results as an uninterrupted search).

    With ``is_file``, ``example`` is a scenario or scene file and the searches run on its
    campaign model (what ``hmhs evaluate --config`` simulates: the built-in intersection's
    parameters, or a scene), sensing through its ``[measurement]`` table unless ``measurement``
    is given.
    """
    from hmhs.app import campaign_report as report
    from hmhs.campaign.core import CampaignScene, check_scene_supervisors, check_supervisors
    from hmhs.campaign.falsify import FalsificationSpec
    from hmhs.campaign.falsify import falsify as run

    params: Any
    if is_file:  # the file's campaign model: the built-in intersection's or a scene
        from hmhs import config

        model = config.load(example)
        from hmhs.app.evaluate import campaign_spec

        params = campaign_spec(model).params
        example = model.name
        if measurement is None:
            measurement = model.measurement
    elif example not in EXAMPLES:
        raise field_error(ConfigError, "example", f"must be one of {list(EXAMPLES)}", example)
    elif example == "four-way":
        from hmhs.examples import four_way as fw

        params = fw.campaign_model()
    else:
        from hmhs.examples.intersection import IntersectionParams

        params = IntersectionParams()
    scene = isinstance(params, CampaignScene)
    names = check_scene_supervisors(supervisor, params.scene) if scene else check_supervisors(supervisor)
    import dataclasses

    m = measurement
    jobs: list[tuple[str, float, bool, Any]] = [(n, disturbance_scale, stop_at_first, m) for n in names]
    if negative_controls:
        if ("none", disturbance_scale, stop_at_first, m) not in jobs:
            jobs.insert(0, ("none", 1.0, True, m))
        if scene and len(params.scene.agents) > 1:  # one agent: ignoring it = none; 1.5 d̄ instead
            jobs += [(f"ignore:{a.name}", 1.0, True, m) for a in params.scene.agents
                     if f"ignore:{a.name}" not in names]
        else:
            jobs += [(n, 1.5, True, m) for n in names if n != "none" and disturbance_scale != 1.5]
        if m is not None and m.robust:
            ignored = dataclasses.replace(m, robust=False)
            jobs += [(n, disturbance_scale, True, ignored) for n in names if n != "none"]
    extra = {"batch": 1024} if scene else {}  # (B, N, S) arrays per batch
    specs = [
        FalsificationSpec(
            supervisor=name, disturbance_scale=scale, horizon=horizon, segments=segments,
            corners=corners, sobol=sobol, de_popsize=de_popsize, de_maxiter=de_maxiter, seed=seed,
            stop_at_first=stop, params=params, measurement=meas, **extra,
        )
        for name, scale, stop, meas in jobs
    ]
    for s in specs:  # horizon steps, evaluations, delays: before any work
        limits.check_search(s)
    folder = output_folder(default_out(example, "falsify") if out is None else out)
    names_of = [f"job{k}-{s.supervisor}-x{s.disturbance_scale:g}"
                + ("" if s.measurement is None or s.measurement.robust else "-errors-ignored")
                for k, s in enumerate(specs)]
    stores = [open_chunks(folder, s, kind="falsify", chunks=None, resume=resume, name=n, overwrite=overwrite)
              for s, n in zip(specs, names_of, strict=True)]
    record = record_run(folder, {n: s for n, s in zip(names_of, specs, strict=True)}, resume=resume,
                        seeds={"search": seed}, negative_controls=negative_controls)
    echo(f"falsification: seed {seed}, budget corners {corners} + sobol {sobol} + DE popsize "
          f"{de_popsize} x maxiter {de_maxiter}, horizon {horizon:g} s, {segments} segments")
    results: list[dict[str, Any]] = []
    for spec, store in zip(specs, stores, strict=True):
        with store:
            results.append(run(spec, store=store).to_dict())
            store.mark_complete()
        r = results[-1]
        if spec.measurement is not None and not spec.measurement.robust and spec.supervisor != "none":
            r["supervisor"] = f"{spec.supervisor} (errors ignored)"
        echo(f"  {spec.supervisor} (d x{spec.disturbance_scale:g}): {r['evaluations']} evaluations, "
              f"{r['collisions']} collisions, best {r['best_objective']:.4g} m, {r['seconds']:.1f} s")
    report.print_table(report.falsification_rows(results), title=f"{example}: falsification, seed {seed}")
    path = report.write_json(folder / "falsification.json", {"seed": seed, "results": results})
    fig = report.falsification_figure(results, folder)
    record["outputs"] = [path.name, fig.name, "chunks/"]
    echo(f"wrote {path}, {fig}, chunks/, provenance.json")
    return results
