"""Monte Carlo campaigns: deterministic chunks, Dask execution, metrics.

A campaign of N episodes is split into ``ceil(N / chunk_size)`` chunks. Chunk i draws its episodes
from ``numpy.random.default_rng(chunk_seed(seed, i))`` (a ``SeedSequence`` spawn key, independent
of which process runs it), runs every selected supervisor on those same episodes, and returns
per-episode arrays. Chunks are reassembled in index order, so the metrics are identical whatever
the number of workers (tests check 0, 1 and 2).

Execution: ``workers=0`` (default) runs the chunks in this process, one after the other;
``workers=N`` starts a ``distributed.LocalCluster(n_workers=N, threads_per_worker=1)`` whose
scheduler, workers and dashboard listen on ``listen`` (default ``127.0.0.1``: this machine only;
exposing them is an explicit choice); ``scheduler=ADDRESS`` submits to an existing cluster.
Clusters and clients started here are closed on exit, also on error. A progress bar (rich)
counts finished chunks. A worker that dies mid-campaign is replaced by the scheduler, which
recomputes its chunks elsewhere: a chunk depends only on ``(spec, index)``, so the results are
the same.

Persistence (``store=``, :mod:`hmhs.campaign.store`): each chunk is written to the store as soon
as it arrives (atomically), chunks already in the store are not run again (resume), and the
results returned are read back from the store, so an interrupted and resumed campaign ends with
the same per-episode arrays, hence metrics, as an uninterrupted one. Ctrl-C (``KeyboardInterrupt``)
stops within about a second: in process the running chunk is abandoned; a LocalCluster's worker
processes are killed (they are ours), and futures on an external scheduler are cancelled; then
:class:`CampaignInterrupted` is raised with the number of chunks stored.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hmhs.campaign.core import (
    PLUGIN_SUPERVISORS,
    SUPERVISORS,
    assert_correct,
    check_model,
    check_supervisors,
    model_context,
    run_variant,
)
from hmhs.campaign.episodes import EpisodeDistribution, desired_input, sample_episodes
from hmhs.campaign.stats import (
    RELATIVE_MARGIN,
    clopper_pearson_interval,
    clopper_pearson_upper,
    ordering_check,
    restrictiveness,
    wilson_interval,
)
from hmhs.campaign.store import ChunkStore, open_store
from hmhs.errors import ConfigError, field_error


class ChunkedSpec:
    """The part every chunked campaign specification shares (``episodes`` in chunks of
    ``chunk_size``, one ``seed``): validation and the chunk layout. Mixed into frozen dataclasses
    (:class:`CampaignSpec`, the SUMO and shield campaign specifications), so that the chunk seeds
    and sizes of every campaign follow one rule."""

    episodes: int
    chunk_size: int
    seed: int

    def _check_chunking(self) -> None:
        for name in ("episodes", "chunk_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise field_error(ConfigError, name, "must be a positive integer", v)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise field_error(ConfigError, "seed", "must be a non-negative integer", self.seed)

    @property
    def chunks(self) -> int:
        return -(-int(self.episodes) // int(self.chunk_size))

    def chunk_sizes(self) -> list[int]:
        n, c = int(self.episodes), int(self.chunk_size)
        return [min(c, n - i * c) for i in range(self.chunks)]


@dataclass(frozen=True)
class CampaignSpec(ChunkedSpec):
    """What a campaign runs.

    Parameters
    ----------
    episodes : int
        Number of episodes N (>= 1).
    supervisors : str or tuple of str
        ``"all"`` or names from ``SUPERVISORS``.
    seed : int
        Campaign seed; chunk i uses ``chunk_seed(seed, i)``.
    chunk_size : int
        Episodes per chunk (the unit of parallel work and of vectorisation).
    duration : float
        Simulated time per episode (s); steps = round(duration / dt).
    distribution : EpisodeDistribution
    params : IntersectionParams or CampaignScene
        The model the supervisors and estimators assume (required: e.g.
        ``hmhs.examples.intersection.IntersectionParams()``, the paper's).
    disturbance_scale : float
        Real disturbance bound = scale × d̄ (> 1: the plant violates the model; a negative
        control). Correctness (Def. 10 (i)) is asserted only when scale <= 1.
    measurement : hmhs.measurement.ErrorSetting, optional
        Noisy, delayed sensing (docs/noise.md); collisions are then counted over the episodes
        whose first consistent box admits an input (``safe_start_episodes``).
    """

    episodes: int
    supervisors: Any = "all"
    seed: int = 0
    chunk_size: int = 5000
    duration: float = 60.0
    distribution: EpisodeDistribution = field(default_factory=EpisodeDistribution)
    params: Any = None
    disturbance_scale: float = 1.0
    measurement: Any = None

    def __post_init__(self) -> None:
        check_model(self.params)
        self._check_chunking()
        object.__setattr__(self, "supervisors", check_supervisors(self.supervisors))
        d = float(self.duration)
        if not (math.isfinite(d) and d >= self.params.dt):
            raise field_error(ConfigError, "duration", f"must be finite and >= dt = {self.params.dt}", d)
        s = float(self.disturbance_scale)
        if not (math.isfinite(s) and s > 0):
            raise field_error(ConfigError, "disturbance_scale", "must be finite and > 0", s)
        if not isinstance(self.distribution, EpisodeDistribution):
            raise field_error(ConfigError, "distribution", "must be an EpisodeDistribution",
                              type(self.distribution).__name__)

    @property
    def steps(self) -> int:
        return round(self.duration / self.params.dt)


def chunk_seed(seed: int, index: int) -> int:
    """Deterministic seed of chunk ``index`` (``SeedSequence(seed, spawn_key=(index,))``)."""
    return int(np.random.SeedSequence(int(seed), spawn_key=(int(index),)).generate_state(1)[0])


def run_chunk(spec: CampaignSpec, index: int) -> dict[str, Any]:
    """Draw chunk ``index`` and run every supervisor of ``spec`` on it (a Dask task).

    Returns
    -------
    dict
        ``index``, ``seed``, ``size``, ``seconds``, ``episode`` (initial states, switch times,
        profile and driver kinds) and, per supervisor, the arrays of
        :func:`hmhs.campaign.core.run_variant`.
    """
    start, cpu = time.perf_counter(), time.process_time()
    if not 0 <= index < spec.chunks:
        raise field_error(ConfigError, "index", f"must be in [0, {spec.chunks - 1}]", index)
    params = spec.params
    ctx = model_context(params)
    seed = chunk_seed(spec.seed, index)
    n = spec.chunk_sizes()[index]
    rng = np.random.default_rng(seed)
    batch = sample_episodes(spec.distribution, params, n, spec.steps, rng, ctx.capture_initial)
    safe0 = ~np.asarray(ctx.capture_initial.contains(batch.initial_state), dtype=bool)
    scale = float(spec.disturbance_scale)
    bound = scale * params.d_bar
    dist = batch.w * bound
    out: dict[str, Any] = {
        "index": int(index),
        "seed": seed,
        "size": n,
        "episode": {
            "initial_state": batch.initial_state,
            "switch_times": batch.switch_times,
            "profile": batch.profile,
            "driver": batch.driver,
            "safe_start": safe0,
        },
        "results": {},
    }
    for name in spec.supervisors:
        _STOP.check()  # a Ctrl-C swallowed inside a kernel's first compilation still stops here
        res = run_variant(
            name, ctx, batch.initial_state, batch.switch_times, dist,
            desired_input(batch, params, spec.distribution.cruise_gain, params.dt), spec.duration,
            disturbance_bound=bound if scale != 1.0 else None, seed=seed,
            measurement=spec.measurement,
        )
        if scale <= 1.0:
            assert_correct(name, res, f"chunk {index} (seed {seed})")
        out["results"][name] = res
    out["seconds"] = time.perf_counter() - start
    out["cpu_seconds"] = time.process_time() - cpu  # CPU time of this process: load-independent
    return out


def _progress(total: int, enabled: bool, label: str):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    progress = Progress(
        TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        disable=not enabled, transient=False,
    )
    return progress


class CampaignInterrupted(KeyboardInterrupt):
    """A campaign stopped by Ctrl-C (or SIGTERM turned into ``KeyboardInterrupt``).

    Attributes
    ----------
    done, total : int
        Chunks stored (persisted runs) or finished, and chunks of the campaign.
    folder : Path or None
        The store folder (None without persistence: nothing was kept).
    """

    def __init__(self, done: int, total: int, folder: Any = None) -> None:
        self.done, self.total, self.folder = int(done), int(total), folder
        where = f"stored in {folder}" if folder is not None else "finished (not persisted)"
        super().__init__(f"interrupted: {self.done} of {self.total} chunks {where}")


def _kill_local_workers(cluster: Any) -> None:
    """SIGKILL the worker processes of a LocalCluster we started (a running chunk cannot be
    interrupted inside a worker, and a polite close waits seconds for it)."""
    import signal

    for nanny in list(getattr(cluster, "workers", {}).values()):
        pid = getattr(getattr(nanny, "process", None), "pid", None)
        if pid:
            try:
                os.kill(int(pid), signal.SIGKILL)
            except (OSError, ValueError):
                pass


def execute(
    task: Callable[[Any, int], dict[str, Any]],
    spec: Any,
    n_chunks: int,
    *,
    workers: int = 0,
    scheduler: str | None = None,
    progress: bool = False,
    label: str = "chunks",
    processes: bool = True,
    store: ChunkStore | None = None,
    listen: str = "127.0.0.1",
) -> list[dict[str, Any]]:
    """Run ``task(spec, i)`` for i < n_chunks, in process or on Dask; results in index order.

    The generic engine of every chunked campaign (Monte Carlo here; SUMO, shields): ``task`` must
    be a module-level function whose result depends only on ``(spec, i)`` and is a mapping of
    arrays of one length (rows) and JSON scalars (see :mod:`hmhs.campaign.store`).

    Parameters
    ----------
    task : callable ``(spec, index) -> dict``
    spec : picklable specification
    n_chunks : int
    workers : int
        0: in this process; N: a LocalCluster of N single-thread workers.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:port``).
    progress : bool
        Show a progress bar (rich) of finished chunks.
    processes : bool
        LocalCluster workers as processes (default) or threads of this process (tests).
    store : ChunkStore, optional
        Persist each chunk as it finishes; skip the chunks already stored; return the chunks
        read back from the store.
    listen : str
        Host the LocalCluster's scheduler, workers and dashboard bind to. Default 127.0.0.1
        (reachable from this machine only); ``0.0.0.0`` exposes the unauthenticated dashboard
        and scheduler to the network.

    Raises
    ------
    CampaignInterrupted
        On ``KeyboardInterrupt``; stored chunks are kept, the store stays consistent.
    StoreError
        A chunk cannot be written (full disk, unwritable folder): one line; the store keeps the
        chunks written before.
    """
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 0:
        raise field_error(ConfigError, "workers", "must be an integer >= 0", workers)
    check_listen(listen)
    results: list[dict[str, Any] | None] = [None] * n_chunks
    todo = list(range(n_chunks)) if store is None else store.missing(n_chunks)
    done = n_chunks - len(todo)

    def keep(i: int, chunk: dict[str, Any]) -> None:
        nonlocal done
        if store is None:
            results[i] = chunk
        else:
            store.write(i, chunk)
        done += 1

    def finish() -> list[dict[str, Any]]:
        return results if store is None else store.read_all(n_chunks)  # type: ignore[return-value]

    folder = None if store is None else store.folder
    try:
        with _stop_signals() as stop, _progress(n_chunks, progress, label) as bar:
            job = bar.add_task(label, total=n_chunks, completed=done)
            stop.check()  # a stop requested during the set-up (see request_stop)
            if scheduler is None and workers == 0:
                for i in todo:
                    chunk = task(spec, i)
                    keep(i, chunk)
                    bar.advance(job)
                    stop.check()
                return finish()
            _run_on_dask(task, spec, todo, keep, bar, job, stop, workers=workers, scheduler=scheduler,
                         processes=processes, listen=listen)
    except KeyboardInterrupt:
        raise CampaignInterrupted(done, n_chunks, folder) from None
    return finish()


def local_cluster(workers: int, *, processes: bool = True, listen: str = "127.0.0.1") -> Any:
    """The ``distributed.LocalCluster`` campaigns start: N single-thread workers, bound to ``listen``.

    Scheduler, workers and dashboard listen on ``listen`` only (default 127.0.0.1; the dashboard
    port is free-chosen). Thread workers (``processes=False``) talk over ``inproc://`` and open
    no socket but the dashboard's.
    """
    from distributed import LocalCluster

    check_listen(listen)
    # IPv6 ("[::1]"): the scheduler takes the bracketed host, the dashboard a (host, port) pair
    # (its "host:port" string is split at every colon)
    dashboard: Any = (listen[1:-1], 0) if listen.startswith("[") else f"{listen}:0"
    return LocalCluster(
        n_workers=int(workers), threads_per_worker=1, processes=processes,
        host=listen if processes else None, dashboard_address=dashboard, silence_logs=40,
    )


def _run_on_dask(task: Any, spec: Any, todo: list[int], keep: Callable[[int, Any], None], bar: Any,
                 job: Any, stop: _Stop, *, workers: int, scheduler: str | None, processes: bool,
                 listen: str) -> None:
    from distributed import Client, as_completed

    cluster = None
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=30)
        except (OSError, TimeoutError) as exc:
            raise field_error(
                ConfigError, "scheduler", f"cannot connect to a Dask scheduler ({exc})", scheduler
            ) from None
    else:
        cluster = local_cluster(workers, processes=processes, listen=listen)
        client = Client(cluster)
    futures: list[Any] = []
    try:
        futures = [client.submit(task, spec, i, pure=False) for i in todo]
        where = {f.key: i for i, f in zip(todo, futures, strict=True)}
        for fut in as_completed(futures):
            keep(where[fut.key], fut.result())
            fut.release()
            bar.advance(job)
            stop.check()
    except KeyboardInterrupt:
        if cluster is not None and processes:
            _kill_local_workers(cluster)
        else:
            try:
                client.cancel(futures, force=True)
            except Exception:  # noqa: BLE001 - best effort while stopping
                pass
        raise
    finally:
        _close_quietly(client, cluster)


class _Stop:
    """Whether SIGINT/SIGTERM arrived while a campaign ran (see :func:`_stop_signals`)."""

    requested = False

    def check(self) -> None:
        if self.requested:
            raise KeyboardInterrupt


_STOP = _Stop()


def request_stop() -> None:
    """Ask the running (or the next) campaign of this process to stop after its current chunk.

    For signal handlers installed before a campaign starts (the commands'): a ``KeyboardInterrupt``
    raised while numba compiles a kernel in the campaign's set-up is swallowed by numba, and
    without this flag a Ctrl-C in the first seconds of a cold start was lost (the campaign ran to
    its end and exited 0). Cleared by :func:`clear_stop` and when a campaign ends.
    """
    _STOP.requested = True


def clear_stop() -> None:
    """Forget a stop request (see :func:`request_stop`)."""
    _STOP.requested = False


@contextlib.contextmanager
def _stop_signals() -> Iterator[_Stop]:
    """Remember SIGINT/SIGTERM in a flag, then let the current handler act (main thread only).

    A ``KeyboardInterrupt`` raised while numba loads or compiles a kernel can be swallowed (numba
    prints it and goes on: measured on the first chunk). The flag makes sure the campaign still
    stops: it is checked after every chunk and between the supervisors of a chunk
    (:func:`run_chunk`). Ignored signals (``SIG_IGN``) stay ignored.
    """
    import signal
    import threading

    # a request that arrived before (request_stop, set by the caller's handlers) is kept
    if threading.current_thread() is not threading.main_thread():
        yield _STOP
        return
    old: dict[int, Any] = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        prev = signal.getsignal(sig)
        if prev in (signal.SIG_IGN, None) or (sig == signal.SIGTERM and prev == signal.SIG_DFL):
            continue

        def handler(signum: int, frame: Any, prev: Any = prev) -> None:
            _STOP.requested = True
            if callable(prev):
                prev(signum, frame)
            raise KeyboardInterrupt

        old[sig] = prev
        signal.signal(sig, handler)
    try:
        yield _STOP
    except Exception:
        # numba turns a KeyboardInterrupt inside a compile or its cache write into another error
        # (seen: RuntimeError "no compiled object yet"): after a stop request it is the interrupt
        if _STOP.requested:
            raise KeyboardInterrupt from None
        raise
    finally:
        for sig, prev in old.items():
            signal.signal(sig, prev)
        _STOP.requested = False


def check_listen(listen: Any) -> None:
    bracketed = isinstance(listen, str) and listen.startswith("[") and listen.endswith("]")
    if not isinstance(listen, str) or not listen.strip() or "://" in listen or (
            ":" in listen and not bracketed) or " " in listen:
        raise field_error(ConfigError, "listen", "must be a host name or IP address, without a port", listen)


def _close_quietly(client: Any, cluster: Any) -> None:
    for obj in (client, cluster):
        if obj is None:
            continue
        try:
            obj.close(timeout=5)
        except Exception:  # noqa: BLE001 - closing after an error must not hide the error
            pass


@dataclass
class CampaignResult:
    """Per-episode arrays (chunks concatenated in index order) and the metrics computed from them.

    Attributes
    ----------
    spec : CampaignSpec
    chunk_seeds : list of int
    episode : dict of arrays (initial_state, switch_times, profile, driver, safe_start)
    results : dict supervisor -> dict of (N,) arrays (see ``run_variant``)
    metrics : dict, JSON-ready (see :func:`campaign_metrics`)
    seconds : float, wall time of the run
    """

    spec: CampaignSpec
    chunk_seeds: list[int]
    episode: dict[str, np.ndarray]
    results: dict[str, dict[str, np.ndarray]]
    metrics: dict[str, Any]
    seconds: float


def _stats(x: np.ndarray) -> dict[str, float | None]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"count": 0, "mean": None, "median": None, "p95": None, "max": None}
    return {
        "count": int(x.size),
        "mean": float(np.mean(x)),
        "median": float(np.median(x)),
        "p95": float(np.quantile(x, 0.95)),
        "max": float(np.max(x)),
    }


def supervisor_metrics(name: str, r: dict[str, np.ndarray], safe: np.ndarray, steps: int,
                       dt: float) -> dict[str, Any]:
    """Metrics of one supervisor from its per-episode arrays (definitions in docs/campaigns.md)."""
    n = int(r["collision"].shape[0])
    n_safe = int(np.sum(safe))
    coll_safe = int(np.sum(r["collision"] & safe))
    total_steps = n * steps
    m: dict[str, Any] = {
        "episodes": n,
        "safe_start_episodes": n_safe,
        "collisions": coll_safe,
        "collisions_all_starts": int(np.sum(r["collision"])),
        "collision_rate_upper95": clopper_pearson_upper(coll_safe, n_safe) if n_safe else None,
        "collision_rate_ci95": list(clopper_pearson_interval(coll_safe, n_safe)) if n_safe else None,
        "episodes_with_override": int(np.sum(r["overrides"] > 0)),
        "override_episode_share": float(np.mean(r["overrides"] > 0)),
        "override_episode_share_ci95": list(wilson_interval(int(np.sum(r["overrides"] > 0)), n)),
        "override_step_share": float(np.sum(r["overrides"]) / total_steps),
        "mean_abs_u_minus_ud": float(np.sum(r["abs_du"]) / total_steps),
        "cleared_share": float(np.mean(np.isfinite(r["clear_time"]))),
        "clear_time": _stats(r["clear_time"]),
        "min_separation": {
            "min": float(np.min(r["min_separation"][safe])) if n_safe else None,
            "p01": float(np.quantile(r["min_separation"][safe], 0.01)) if n_safe else None,
            "p05": float(np.quantile(r["min_separation"][safe], 0.05)) if n_safe else None,
            "median": float(np.median(r["min_separation"][safe])) if n_safe else None,
        },
    }
    if name == "none" or name in PLUGIN_SUPERVISORS:  # no estimate (rss: no intent)
        m["estimator"] = None
        return m
    viol = int(np.sum(r["violations"]))
    reached_b = np.isfinite(r["b_time"])
    delay = (r["singleton_time"] - r["b_time"])[reached_b]
    m["estimator"] = {
        "violation_steps": viol,
        "correct_step_share": 1.0 - viol / total_steps,
        "mean_estimate_size": float(np.sum(r["size_sum"]) / total_steps),
        "episodes_reaching_b": int(np.sum(reached_b)),
        "singleton_share": float(np.mean(np.isfinite(delay))) if delay.size else None,
        "time_to_singleton_after_b": _stats(delay),
        "inconsistent_episodes": int(np.sum(r["inconsistent"])),
    }
    return m


def campaign_metrics(spec: CampaignSpec, chunk_seeds: list[int], episode: dict[str, np.ndarray],
                     results: dict[str, dict[str, np.ndarray]], seconds: float) -> dict[str, Any]:
    """JSON-ready metrics: per supervisor, plus the measured restrictiveness ordering."""
    safe = episode["safe_start"]
    per = {
        name: supervisor_metrics(name, r, safe & ~r.get("initial_infeasible", False), spec.steps,
                                 spec.params.dt)
        for name, r in results.items()
    }
    # clearing times compared on the episodes every supervisor cleared (the means above are over
    # different episode sets: a supervisor that clears fewer episodes drops the slow ones)
    both = np.logical_and.reduce([np.isfinite(r["clear_time"]) for r in results.values()])
    for name, r in results.items():
        per[name]["clear_time_paired"] = {"episodes": int(np.sum(both)), **_stats(r["clear_time"][both])}
    order = sorted((s for s in per if s != "none"), key=lambda s: per[s]["mean_abs_u_minus_ud"])
    out: dict[str, Any] = {
        "campaign": {
            "episodes": int(spec.episodes),
            "steps": spec.steps,
            "dt": spec.params.dt,
            "duration": spec.duration,
            "seed": int(spec.seed),
            "chunk_size": int(spec.chunk_size),
            "chunk_seeds": chunk_seeds,
            "disturbance_scale": float(spec.disturbance_scale),
            "measurement": None if spec.measurement is None else spec.measurement.to_dict(),
            "supervisors": list(spec.supervisors),
            "distribution": spec.distribution.to_dict(),
            "params": spec.params.to_dict(),
            "seconds": seconds,
        },
        "supervisors": per,
        "restrictiveness_order": order,
    }
    # the supervisors ran on the same episodes: paired intervals of per-episode mean |u - u_d|
    du = {name: r["abs_du"] / spec.steps for name, r in results.items()}
    out["restrictiveness"] = (restrictiveness(du, order, relative_margin=RELATIVE_MARGIN)
                              if len(order) > 1 else [])
    if {"oracle", "estimator", "unaware"} <= per.keys():
        key = "mean_abs_u_minus_ud"
        m = RELATIVE_MARGIN
        out["ordering_checks"] = {
            f"oracle<=estimator ({key})": ordering_check(du["oracle"], du["estimator"], strict=False,
                                                         relative_margin=m),
            f"estimator<unaware ({key})": ordering_check(du["estimator"], du["unaware"], strict=True,
                                                         relative_margin=m),
        }
    if {"estimator", "rss"} <= per.keys():
        out["rss_comparison"] = rss_comparison(results["estimator"], results["rss"],
                                               safe & ~results["estimator"].get("initial_infeasible", False),
                                               spec.steps)
        out.setdefault("ordering_checks", {}).update(out["rss_comparison"]["checks"])
    return out


#: The claim the ``rss`` comparison states (docs/rss.md).
RSS_CLAIM = "hmhs overrides less than rss at no more collisions"


def rss_comparison(hmhs: dict[str, np.ndarray], rss: dict[str, np.ndarray], safe: np.ndarray,
                   steps: int) -> dict[str, Any]:
    """hmhs (the ``estimator`` variant) against ``rss`` on the same episodes.

    The claim :data:`RSS_CLAIM` has two parts, each a paired check (:func:`ordering_check`):
    hmhs's share of overridden steps is below rss's (strict), and hmhs's collision indicator is
    at most rss's (over the episodes started outside the capture set). It ``holds`` when both
    hold, is ``contradicted`` when either is, and is ``not significant`` otherwise. Also paired:
    mean |u − u_d| and the time to clear the zones (episodes both cleared).
    """
    if int(np.sum(safe)) < 2 or hmhs["overrides"].size < 2:
        return {"claim": RSS_CLAIM, "status": "not significant", "collisions": None, "checks": {}}
    ov = "estimator<rss (override step share)"
    co = "estimator<=rss (collisions, safe starts)"
    checks = {
        ov: ordering_check(hmhs["overrides"] / steps, rss["overrides"] / steps, strict=True),
        co: ordering_check(hmhs["collision"][safe].astype(float), rss["collision"][safe].astype(float),
                           strict=False),
        "estimator<rss (mean |u-ud|)": ordering_check(hmhs["abs_du"] / steps, rss["abs_du"] / steps,
                                                      strict=True),
    }
    both = np.isfinite(hmhs["clear_time"]) & np.isfinite(rss["clear_time"])
    if int(np.sum(both)) >= 2:
        checks["estimator<rss (clear time, both cleared)"] = ordering_check(
            hmhs["clear_time"][both], rss["clear_time"][both], strict=True)
    parts = (checks[ov]["status"], checks[co]["status"])
    status = ("contradicted" if "contradicted" in parts else
              "holds" if parts == ("holds", "holds") else "not significant")
    return {
        "claim": RSS_CLAIM, "status": status,
        "collisions": {"estimator": int(np.sum(hmhs["collision"][safe])),
                       "rss": int(np.sum(rss["collision"][safe])), "episodes": int(np.sum(safe)),
                       "rss_only": int(np.sum(rss["collision"][safe] & ~hmhs["collision"][safe])),
                       "estimator_only": int(np.sum(hmhs["collision"][safe] & ~rss["collision"][safe]))},
        "checks": checks,
    }


def campaign_store(spec: CampaignSpec, folder: Any, *, resume: bool = False) -> ChunkStore:
    """Open (create or, with ``resume``, reopen) the chunk store of a Monte Carlo campaign.

    A store written for another specification is refused (``StoreError`` naming the first
    differing field, e.g. ``seed`` or ``params.d_bar``).
    """
    return open_store(folder, spec, kind="campaign", chunks=spec.chunks, resume=resume)


def run_campaign(
    spec: CampaignSpec,
    *,
    workers: int = 0,
    scheduler: str | None = None,
    progress: bool = False,
    processes: bool = True,
    store: ChunkStore | None = None,
    listen: str = "127.0.0.1",
) -> CampaignResult:
    """Run a campaign (chunks in process, on a LocalCluster, or on a given scheduler).

    With ``store`` (:func:`campaign_store`), chunks are persisted as they finish, chunks already
    stored are skipped, and the metrics are computed from the stored chunks: an interrupted,
    then resumed campaign gives the same metrics as an uninterrupted one.

    Raises
    ------
    EstimatorError
        An estimator lost the true mode (Def. 10 (i)) in a run with the model's disturbance bound.
    ConfigError
        Bad specification or execution options.
    CampaignInterrupted
        Ctrl-C; the chunks stored so far are kept.
    StoreError
        The store cannot be written (one line; the chunks already written stay valid).
    """
    start = time.perf_counter()
    if store is not None and store.spec_sha256 != campaign_store_hash(spec):
        raise field_error(ConfigError, "store", "was opened for another specification", str(store.folder))
    resumed = 0 if store is None else len(store.completed())
    chunks = execute(run_chunk, spec, spec.chunks, workers=workers, scheduler=scheduler,
                     progress=progress, label="episodes chunks", processes=processes, store=store,
                     listen=listen)
    seeds = [c["seed"] for c in chunks]
    episode = {k: np.concatenate([c["episode"][k] for c in chunks]) for k in chunks[0]["episode"]}
    results = {
        name: {k: np.concatenate([c["results"][name][k] for c in chunks]) for k in chunks[0]["results"][name]}
        for name in spec.supervisors
    }
    seconds = time.perf_counter() - start
    metrics = campaign_metrics(spec, seeds, episode, results, seconds)
    metrics["campaign"]["chunk_seconds"] = [round(c["seconds"], 3) for c in chunks]
    metrics["campaign"]["cpu_seconds"] = round(sum(c["cpu_seconds"] for c in chunks), 3)
    if store is not None:
        metrics["campaign"]["store"] = {"folder": str(store.folder), "resumed_chunks": resumed}
    return CampaignResult(spec, seeds, episode, results, metrics, seconds)


def campaign_store_hash(spec: CampaignSpec) -> str:
    """The specification hash a store of ``spec`` carries (:func:`hmhs.campaign.store.spec_hash`)."""
    from hmhs.campaign.store import spec_hash, spec_record

    return spec_hash(spec_record(spec))


def replace_spec(spec: CampaignSpec, **changes: Any) -> CampaignSpec:
    """``dataclasses.replace`` for specs (validated again)."""
    return dataclasses.replace(spec, **changes)


__all__ = [
    "SUPERVISORS",
    "CampaignInterrupted",
    "clear_stop",
    "request_stop",
    "CampaignResult",
    "CampaignSpec",
    "campaign_metrics",
    "campaign_store",
    "check_listen",
    "chunk_seed",
    "execute",
    "replace_spec",
    "run_campaign",
    "run_chunk",
]
