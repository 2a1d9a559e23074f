"""Body of ``hmhs evaluate``: one campaign from a scenario file, a table, metrics.json, figures.

One source of truth: ``hmhs evaluate intersection`` is ``hmhs evaluate --config`` on the shipped
scenario file ``hmhs/examples/intersection.toml`` (``hmhs init --example intersection`` writes
it out); its ``[campaign]`` table holds the defaults (10 000 episodes of 60 s = 600 steps), and
options given on the command line override them. Without ``--out`` the results go to
``runs/<name>/evaluate`` and the command says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hmhs.app import limits
from hmhs.app.output import output_folder, write_file
from hmhs.app.runs import open_chunks, record_run, recorded
from hmhs.errors import ConfigError, field_error


def echo(text: str) -> None:
    print(text, flush=True)


def default_out(name: str, command: str) -> Path:
    """Default output folder of a campaign command: ``runs/<name>/<command>``."""
    return Path("runs") / name / command


def check_execution(workers: Any, scheduler: str | None) -> None:
    """Validate ``--workers`` / ``--scheduler`` before any banner or work."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise field_error(ConfigError, "--workers", "must be an integer >= 0", workers)
    if scheduler is not None and not str(scheduler).strip():
        raise field_error(ConfigError, "--scheduler", "must be a scheduler address", scheduler)


def check_listen_host(listen: Any, allow_remote: bool = False) -> bool:
    """``--listen``: a loopback host (127.0.0.0/8, ``::1`` written ``[::1]``, ``localhost``) unless
    ``allow_remote``; then a warning is printed on stderr. Returns whether it is loopback.

    The LocalCluster's scheduler, workers and dashboard have no authentication: bound to any
    other address (``0``, ``0.0.0.0``, a LAN address, a host name), anyone who can reach the
    machine can run code in them.
    """
    import ipaddress
    import sys

    from hmhs.campaign.runner import check_listen

    try:
        check_listen(listen)
    except ConfigError as exc:
        raise ConfigError(f"--{exc}") from None
    host = listen[1:-1] if listen.startswith("[") else listen
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host.lower() == "localhost"
    if not loopback:
        if not allow_remote:
            raise field_error(ConfigError, "--listen", "is not a loopback address: the Dask "
                              "scheduler, workers and dashboard (unauthenticated) would be reachable "
                              "from the network; add --allow-remote to do that", listen)
        print(f"warning: --listen {listen}: the Dask scheduler, workers and dashboard accept "
              "unauthenticated connections from the network", file=sys.stderr, flush=True)
    return loopback


@recorded("evaluate")
def evaluate(
    source: str,
    *,
    is_file: bool = False,
    out: str | None = None,
    workers: int = 0,
    scheduler: str | None = None,
    progress: bool = True,
    figures: bool = True,
    resume: bool = False,
    listen: str = "127.0.0.1",
    allow_remote: bool = False,
    overwrite: bool = False,
    **overrides: Any,
) -> dict[str, Any]:
    """Run a campaign: ``source`` names a shipped scenario (``intersection``) or, with
    ``is_file``, a scenario file. ``overrides``: episodes, seed, chunk_size, duration,
    supervisors, disturbance_scale (None = the file's value).

    Checks everything (file, settings, execution options, output folder) before the banner;
    prints the comparison table, writes ``metrics.json`` and the figures; returns the metrics.
    Chunks are stored in ``OUT/chunks`` as they finish; ``resume`` continues an interrupted run
    (``hmhs.app.runs.open_chunks``); ``provenance.json`` records what ran.
    """
    from hmhs import config

    model = config.load(source if is_file else config.example_path(source))
    spec, name = campaign_spec(model, **overrides), model.name
    limits.check_campaign(spec, overrides)  # episodes, chunks, steps, delays: before any work
    extra = {"scenario": {"name": model.name, "config": model.source}}
    check_execution(workers, scheduler)
    check_listen_host(listen, allow_remote)
    folder = output_folder(default_out(name, "evaluate") if out is None else out)
    return run_spec(
        spec, str(source), folder, workers=workers, scheduler=scheduler, progress=progress,
        figures=figures, extra=extra,
        resume=resume, listen=listen, overwrite=overwrite,
    )


def campaign_spec(model: Any, **overrides: Any) -> Any:
    """The campaign a loaded file runs (``hmhs evaluate --config``, ``hmhs falsify --config``).

    A two-agent file of the paper's intersection structure runs with the paper's parameter record
    (``hmhs.examples.intersection.params_from_file``): the same metrics per supervisor as its
    scene of one agent, and the records of the shipped ``intersection`` campaign. Every other file
    runs its ``campaign_spec()`` (a scene).
    """
    from hmhs import config

    if isinstance(model, config.ScenarioModel):
        from hmhs.examples.intersection import params_from_file

        try:
            return model.campaign_spec(params=params_from_file(model), **overrides)
        except ConfigError as exc:
            if "differs from the built-in intersection model's structure" not in str(exc):
                raise
    return model.campaign_spec(**overrides)


def run_spec(
    spec: Any,
    label: str,
    folder: Path,
    *,
    workers: int = 0,
    scheduler: str | None = None,
    progress: bool = True,
    figures: bool = True,
    extra: dict[str, Any] | None = None,
    resume: bool = False,
    listen: str = "127.0.0.1",
    overwrite: bool = False,
) -> dict[str, Any]:
    """Run a checked ``CampaignSpec``, print the table, write ``metrics.json`` (+ figures) to a
    checked ``folder``; ``extra`` entries are added to the metrics."""
    from hmhs.app import campaign_report as report
    from hmhs.campaign.runner import check_listen, chunk_seed, run_campaign

    check_listen(listen)
    store = open_chunks(folder, spec, kind="campaign", chunks=spec.chunks, resume=resume,
                        overwrite=overwrite)
    record = record_run(
        folder, spec, resume=resume,
        seeds={"campaign": spec.seed, "chunks": [chunk_seed(spec.seed, i) for i in range(spec.chunks)]},
        execution={"workers": workers, "scheduler": scheduler, "listen": listen, "resume": resume},
        **(extra or {}),
    )

    where = "in process" if scheduler is None and workers == 0 else (
        f"scheduler {scheduler}" if scheduler else f"LocalCluster({workers} workers)")
    echo(f"campaign ({label}): {spec.episodes} episodes x {spec.steps} steps, {spec.chunks} chunks "
          f"of {spec.chunk_size}, seed {spec.seed} (chunk i: SeedSequence({spec.seed}, "
          f"spawn_key=(i,))), {where}")
    # the final writes happen inside the store's lock, and the store is marked complete only
    # after them: a full disk there leaves an incomplete store that --resume finishes
    with store:
        if resume:
            echo(f"resuming {store.folder}: {len(store.completed())} of {spec.chunks} chunks stored")
        result = run_campaign(spec, workers=workers, scheduler=scheduler, progress=progress,
                              store=store, listen=listen)
        result.metrics.update(extra or {})
        report.print_table(report.campaign_rows(result.metrics, compact=True),
                           title=f"{label}: {spec.episodes} episodes, seed {spec.seed}, "
                                 f"d scale {spec.disturbance_scale:g}, {result.seconds:.1f} s",
                           caption=report.COMPACT_KEY)
        for line in report.restrictiveness_lines(result.metrics):
            echo(line)
        written = [report.write_json(folder / "metrics.json", result.metrics)]
        written.append(write_file(folder / "table.md",
                                  report.markdown_table(report.campaign_rows(result.metrics)) + "\n"))
        if figures:
            written += report.campaign_figures(result, folder)
        store.mark_complete()
    record["outputs"] = [p.name for p in written] + ["chunks/"]
    echo(f"wrote {folder}/: " + ", ".join(p.name for p in written) + f", chunks/ ({spec.chunks} chunks), "
          "provenance.json")
    return result.metrics
