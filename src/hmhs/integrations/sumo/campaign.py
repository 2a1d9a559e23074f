"""SUMO campaigns: many episodes of random traffic, on the campaign's deterministic Dask chunks.

Chunk i draws its episodes from ``numpy.random.default_rng(chunk_seed(seed, i))``
(``hmhs.campaign.runner``) and runs every selected supervisor on the same episodes (same
initial states, same foe types, same SUMO seed, so SUMO's traffic is the same until the ego's
behaviour differs). One libsumo simulation per worker process (libsumo allows one per process),
reloaded per episode. Results per episode, reassembled in chunk order: identical for any number
of workers.

Supervisors: ``hmhs`` (the scene's supervisor with its estimators), ``unaware`` (the same
supervisor with every estimate frozen at all modes: the mode-unaware one), ``none`` (the nominal
driver alone). With a measurement setting (``SumoCampaignSpec.measurement``) the readings are
SUMO's state plus errors drawn per episode (``measured.sensor``, seed
``measured.episode_error_seed``: the same errors for every supervisor of an episode), ``hmhs``
and ``unaware`` are ``measured.MeasuredFallbackController`` and ``hmhs-ignore-errors`` is the
negative control (FallbackController fed the readings as the state).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmhs.campaign.runner import ChunkedSpec
from hmhs.errors import ConfigError, field_error

__all__ = [
    "SUPERVISORS",
    "SumoCampaignSpec",
    "campaign_metrics",
    "chunk_episodes",
    "episode_row",
    "overshoot_stats",
    "rss_comparison",
    "run_chunk",
    "type_names",
]

SUPERVISORS: tuple[str, ...] = ("hmhs", "unaware", "none", "hmhs-no-monitor", "hmhs-ignore-errors", "rss")
#: What a campaign runs unless told otherwise.
DEFAULT_SUPERVISORS: tuple[str, ...] = ("hmhs", "unaware", "none")


@dataclass(frozen=True)
class SumoCampaignSpec(ChunkedSpec):
    """What a SUMO campaign runs (``episodes`` episodes in chunks of ``chunk_size``).

    ``measurement``: an ``hmhs.measurement.ErrorSetting`` (reading errors, delays, error policy
    and seed; None: exact readings), recorded in the metrics.
    """

    episodes: int
    seed: int = 0
    chunk_size: int = 50
    duration: float = 30.0
    dt: float = 0.1
    supervisors: tuple[str, ...] = DEFAULT_SUPERVISORS
    measurement: Any = None
    #: a user's network (``scenario.SumoScenario``, SUMO's route file written); None: the shipped one
    scenario: Any = None

    def __post_init__(self) -> None:
        from hmhs.measurement import ErrorSetting

        self._check_chunking()
        if self.measurement is not None and not isinstance(self.measurement, ErrorSetting):
            raise field_error(ConfigError, "measurement", "must be an ErrorSetting or None",
                              type(self.measurement).__name__)
        if self.measurement is not None:
            from hmhs.integrations.sumo.measured import MEASURED_SUPERVISORS

            self.measurement.model.delay_steps(self.dt)  # multiples of dt
            if any(s not in MEASURED_SUPERVISORS for s in self.supervisors):
                raise field_error(ConfigError, "supervisors", "must be names from "
                                  f"{list(MEASURED_SUPERVISORS)} with a measurement setting",
                                  tuple(self.supervisors))
        elif "hmhs-ignore-errors" in self.supervisors:  # with exact readings it is hmhs itself
            raise field_error(ConfigError, "supervisors", "hmhs-ignore-errors needs reading errors "
                              "(a measurement setting)", tuple(self.supervisors))
        if not (math.isfinite(self.duration) and self.duration > self.dt):
            raise field_error(ConfigError, "duration", f"must be > dt = {self.dt!r} (s)", self.duration)
        sup = tuple(self.supervisors)
        bad = [s for s in sup if s not in SUPERVISORS]
        if not sup or bad:
            raise field_error(ConfigError, "supervisors", f"must be names from {list(SUPERVISORS)}", sup)
        object.__setattr__(self, "supervisors", sup)
        if self.scenario is not None and ("rss" in sup or self.measurement is not None):
            raise field_error(ConfigError, "--net", "runs hmhs, unaware, hmhs-no-monitor and none with "
                              "exact readings (rss and reading errors: the shipped junction only)", sup)
        if "rss" in sup:  # the rss extra: refused here, before any worker starts
            try:
                import hmhs.integrations.rss.sumo  # noqa: F401
            except ModuleNotFoundError as exc:
                raise field_error(ConfigError, "supervisors", "rss needs the rss extra: "
                                  f"pip install 'hmhs[rss]' ({exc})", sup) from None



def episode_row(record: Any, setup: Any, controller: Any = None) -> dict[str, Any]:
    """Per-episode metrics of one record (collision as SUMO detects it, crossing, overrides, model,
    the stop overshoot ``Δ`` against the zones' widening, and with a measured ``controller`` its
    ego consistency and initial feasibility)."""
    from hmhs.integrations.sumo.supervision import violations

    col = record.collision
    steps = len(record.u)
    viol = violations(record, setup)
    return {
        "collision": col is not None,
        # index of the foe hit, 0-based (-1: none, -2: a vehicle that is not a foe)
        "collision_with": -1 if col is None else (
            int(col["with"][3:]) - 1 if col["with"].startswith("foe") else -2
        ),
        "crossed": record.crossing_time is not None,
        "crossing_time": np.nan if record.crossing_time is None else float(record.crossing_time),
        "steps": steps,
        "override_steps": int(np.count_nonzero(record.overridden)),
        "mean_abs_correction": float(np.mean(np.abs(record.u - record.u_desired))) if steps else 0.0,
        "violation_steps": viol["steps"],           # (N,) steps outside every mode of the estimate
        "violation_hull_steps": viol["hull_steps"],  # (N,) steps outside the hull of all modes
        "violation_open_steps": viol["open_steps"],  # (N,) of those, while the ego had not cleared
        "flagged": viol["flagged"],                  # (N,) the monitor flagged the foe
        "control_seconds": float(record.control_seconds.sum()),
        "sumo_seconds": float(record.step_seconds.sum()),
        "captured_steps": int(sum(1 for e in record.extra if e and e.get("in_capture"))),
        "captured_unflagged_steps": int(sum(1 for e in record.extra
                                            if e and e.get("in_capture") and not np.any(e.get("flags")))),
        "rest_in_open_zone_steps": rest_in_open_zone(record, setup),
        **overshoot_stats(record, setup),
        "ego_inconsistent": bool(getattr(controller, "ego_inconsistent", False)),
        "initial_infeasible": bool(getattr(controller, "initial_infeasible", False)),
        **({f"junction_{k}": v for k, v in record.info["junction_check"].items()}
           if "junction_check" in record.info else {}),
    }


def rss_comparison(a: dict[str, np.ndarray], b: dict[str, np.ndarray], duration: float) -> dict[str, Any]:
    """hmhs (``a``) against ``rss`` (``b``) on the same episodes: the claim "hmhs overrides less
    than rss at no more collisions" (``hmhs.campaign.runner.RSS_CLAIM``: the paired per-episode
    share of overridden steps strictly lower and the paired collision indicator at most rss's),
    plus paired checks of the other override measures (episodes overridden; overridden steps
    where neither collided: an episode ends at its collision), crossings, crossing time (where
    neither collided, not crossed counted as the duration) and mean |u − u_d|."""
    from hmhs.campaign.runner import RSS_CLAIM
    from hmhs.campaign.stats import ordering_check

    n = int(a["collision"].shape[0])
    if n < 2:
        return {"claim": RSS_CLAIM, "status": "not significant", "checks": {}}
    share = {k: v["override_steps"] / np.maximum(v["steps"], 1) for k, v in (("a", a), ("b", b))}
    # episodes end at a collision: step counts and crossing times compare where neither collided
    ok = ~a["collision"].astype(bool) & ~b["collision"].astype(bool)
    cens = {k: np.where(v["crossed"], v["crossing_time"], duration)[ok] for k, v in (("a", a), ("b", b))}
    ov, co = "hmhs<rss (override step share)", "hmhs<=rss (collisions)"
    checks = {
        ov: ordering_check(share["a"], share["b"], strict=True),
        co: ordering_check(a["collision"].astype(float), b["collision"].astype(float), strict=False),
        "hmhs<rss (episodes overridden)": ordering_check(
            (a["override_steps"] > 0).astype(float), (b["override_steps"] > 0).astype(float), strict=True),
        "hmhs<rss (mean |u-ud|)": ordering_check(a["mean_abs_correction"], b["mean_abs_correction"],
                                                 strict=True),
        "hmhs>=rss (crossed)": ordering_check(b["crossed"].astype(float), a["crossed"].astype(float),
                                              strict=False),
    }
    if int(ok.sum()) >= 2:
        checks["hmhs<rss (override steps, neither collided)"] = ordering_check(
            a["override_steps"][ok].astype(float), b["override_steps"][ok].astype(float), strict=True)
        checks["hmhs<rss (crossing time, neither collided, not crossed = duration)"] = ordering_check(
            cens["a"], cens["b"], strict=True)
    parts = (checks[ov]["status"], checks[co]["status"])
    status = ("contradicted" if "contradicted" in parts else
              "holds" if parts == ("holds", "holds") else "not significant")
    ca, cb = a["collision"].astype(bool), b["collision"].astype(bool)
    return {"claim": RSS_CLAIM, "status": status,
            "collisions": {"hmhs": int(ca.sum()), "rss": int(cb.sum()), "episodes": n,
                           "rss_only": int((cb & ~ca).sum()), "hmhs_only": int((ca & ~cb).sum())},
            "checks": checks}


def overshoot_stats(record: Any, setup: Any) -> dict[str, Any]:
    """SUMO's ego ahead of the model's in ``record`` (standstill overshoots,
    ``supervision.FallbackController``; with a measured controller the bound Δhi): the largest
    offset ``delta_max`` (m), and ``gap_exceeded_steps``, the steps where it exceeded the zones'
    widening (no guarantee claimed there)."""
    deltas = [float(e["delta"]) for e in record.extra if e and "delta" in e]
    return {"delta_max": max(deltas, default=0.0),
            "gap_exceeded_steps": int(sum(d > setup.gap for d in deltas))}


def rest_in_open_zone(record: Any, setup: Any) -> int:
    """Steps where the ego (SUMO's position) is at rest inside the ego interval of a zone (before
    the stop widening) whose foe has not passed its own interval: what the keep-clear rule of
    ``supervision.FallbackController`` is for."""
    x = record.x
    rest = x[:, 1] == 0.0
    out = np.zeros(x.shape[0], dtype=bool)
    for i, z in enumerate(setup.zones):
        out |= rest & (x[:, 0] > z.ego[0] + setup.gap) & (x[:, 0] < z.ego[1]) & (x[:, 2 + 2 * i] < z.agent[1])
    return int(out.sum())


def type_names(spec: SumoCampaignSpec | None = None) -> list[str]:
    """Foe type names in the order of the integer codes of ``episode.foe_types``."""
    from hmhs.integrations.sumo.calibration import FOE_TYPES

    if spec is not None and spec.scenario is not None:
        return sorted(spec.scenario.foe_types)
    return sorted(FOE_TYPES)


def setup_of(spec: SumoCampaignSpec) -> Any:
    """The scene of a campaign: the shipped junction's, or its scenario's (``scenario_setup``)."""
    from hmhs.integrations.sumo.supervision import fourway_setup, scenario_setup

    return fourway_setup(spec.dt) if spec.scenario is None else scenario_setup(spec.scenario, spec.dt)


def chunk_episodes(spec: SumoCampaignSpec, index: int) -> list[Any]:
    """The episodes of chunk ``index`` (drawn from its seed exactly as :func:`run_chunk` does)."""
    from hmhs.campaign.runner import chunk_seed
    from hmhs.integrations.sumo.episode import sample_episode

    setup = setup_of(spec)
    rng = np.random.default_rng(chunk_seed(spec.seed, index))
    spawn = None if spec.scenario is None else setup.spawn
    return [sample_episode(rng, setup.speed_factors, spec.duration, spawn)
            for _ in range(spec.chunk_sizes()[index])]


def controller(setup: Any, kind: str, setting: Any = None) -> Any:
    """The controller ``kind`` of a SUMO episode: ``rss`` (Responsibility-Sensitive Safety, the
    ``rss`` extra, docs/rss.md) or one of :func:`hmhs.integrations.sumo.measured.controller`'s."""
    from hmhs.integrations.sumo import measured

    if kind != "rss":
        return measured.controller(setup, kind, setting)
    try:
        from hmhs.integrations.rss.sumo import SumoRssController
    except ModuleNotFoundError as exc:
        raise field_error(ConfigError, "supervisor", "rss needs the rss extra: "
                          f"pip install 'hmhs[rss]' ({exc})", kind) from None
    return SumoRssController(setup)


def run_chunk(spec: SumoCampaignSpec, index: int) -> dict[str, Any]:
    """Draw chunk ``index`` and run every supervisor of ``spec`` on it (a Dask task)."""
    from hmhs.campaign.runner import chunk_seed
    from hmhs.integrations.sumo import measured
    from hmhs.integrations.sumo.episode import SumoSession

    start, cpu = time.perf_counter(), time.process_time()
    if not 0 <= index < spec.chunks:
        raise field_error(ConfigError, "index", f"must be in [0, {spec.chunks - 1}]", index)
    setup = setup_of(spec)
    session = (SumoSession(dt=spec.dt, zones_end=setup.zones_end) if spec.scenario is None else
               SumoSession(dt=spec.dt, zones_end=setup.zones_end, setup=setup, junction_check=True))
    seed = chunk_seed(spec.seed, index)
    n = spec.chunk_sizes()[index]
    episodes = chunk_episodes(spec, index)
    setting = spec.measurement
    error_seeds = [0 if setting is None else measured.episode_error_seed(setting, ep.seed) for ep in episodes]
    results: dict[str, dict[str, np.ndarray]] = {}
    for name in spec.supervisors:
        rows = []
        for ep, es in zip(episodes, error_seeds, strict=True):
            ctl = controller(setup, name, setting)
            measure = setup.measure if setting is None else measured.sensor(setting, setup, es)
            rec = session.run(ep, ctl, setup.driver, measure=measure)
            rows.append(episode_row(rec, setup, ctl))
        results[name] = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    types = type_names(spec)
    return {
        "index": int(index),
        "seed": seed,
        "size": n,
        "episode": {
            "foe_types": np.array([[types.index(t) for t in ep.foe_types] for ep in episodes]),
            "sumo_seed": np.array([ep.seed for ep in episodes]),
            "error_seed": np.array(error_seeds, dtype=np.int64),
        },
        "results": results,
        "seconds": time.perf_counter() - start,
        "cpu_seconds": time.process_time() - cpu,
    }


def _stats(x: np.ndarray) -> dict[str, float | None]:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0, "mean": None, "median": None, "p90": None}
    return {"n": int(x.size), "mean": float(x.mean()), "median": float(np.median(x)),
            "p90": float(np.percentile(x, 90))}


def campaign_metrics(spec: SumoCampaignSpec, chunks: list[dict[str, Any]]) -> dict[str, Any]:
    """Metrics of a SUMO campaign from its chunks (in index order).

    Per supervisor: collisions as SUMO detected them (count, rate, one-sided 95 % Clopper-Pearson
    upper bound; by foe type), crossings and crossing time, overridden steps, steps where SUMO's
    drivers left the calibrated model (outside the estimate's modes; outside every mode; while
    the conflict was open), and the controller's and SUMO's time per step. Paired comparisons of
    ``hmhs`` against ``unaware`` (what knowing the intent saves) on the episodes both crossed
    without collision.
    """
    from hmhs.campaign.stats import clopper_pearson_upper

    types = type_names(spec)
    foe_types = np.concatenate([c["episode"]["foe_types"] for c in chunks])
    n = int(foe_types.shape[0])
    res = {name: {k: np.concatenate([c["results"][name][k] for c in chunks])
                  for k in chunks[0]["results"][name]} for name in spec.supervisors}
    out: dict[str, Any] = {
        "episodes": n,
        "seed": spec.seed,
        "chunk_size": spec.chunk_size,
        "chunk_seeds": [c["seed"] for c in chunks],
        "duration": spec.duration,
        "dt": spec.dt,
        "foe_type_counts": {t: int((foe_types == i).sum()) for i, t in enumerate(types)},
        "measurement": None if spec.measurement is None else spec.measurement.to_dict(),
        "supervisors": {},
    }
    for name, r in res.items():
        col = r["collision"].astype(bool)
        k = int(col.sum())
        hit_type = np.where(col & (r["collision_with"] >= 0),
                            foe_types[np.arange(n), np.clip(r["collision_with"], 0, None)], -1)
        steps = int(r["steps"].sum())
        viol, hull, open_ = r["violation_steps"], r["violation_hull_steps"], r["violation_open_steps"]
        by_type = {}
        for i, t in enumerate(types):
            m = foe_types == i
            by_type[t] = {"foe_steps": int((m * r["steps"][:, None]).sum()),
                          "outside_estimate": int(viol[m].sum()), "outside_all_modes": int(hull[m].sum()),
                          "outside_while_open": int(open_[m].sum()),
                          "foes_with_violation": int((viol[m] > 0).sum()), "foes": int(m.sum())}
        out["supervisors"][name] = {
            "collisions": k,
            "collision_rate": k / n,
            "collision_rate_upper95": clopper_pearson_upper(k, n),
            "collisions_by_foe_type": {t: int((hit_type == i).sum()) for i, t in enumerate(types)},
            "crossed": int(r["crossed"].sum()),
            "not_crossed_without_collision": int((~r["crossed"] & ~col).sum()),
            "crossing_time": _stats(np.where(col, np.nan, r["crossing_time"])),
            # episodes without collision, not crossed within the duration counted as the duration
            # (a lower bound of their crossing time): comparable across supervisors
            "crossing_time_censored": _stats(
                np.where(col, np.nan, np.where(r["crossed"], r["crossing_time"], spec.duration))
            ),
            "steps": steps,
            "override_steps": int(r["override_steps"].sum()),
            "override_share": float(r["override_steps"].sum() / max(steps, 1)),
            "episodes_with_override": int((r["override_steps"] > 0).sum()),
            "mean_abs_correction": float(
                np.average(r["mean_abs_correction"], weights=np.maximum(r["steps"], 1))
            ),
            "model_violations": {
                "steps_outside_estimate": int(viol.sum()),
                "steps_outside_all_modes": int(hull.sum()),
                "steps_outside_while_conflict_open": int(open_.sum()),
                "episodes_with_violation": int((viol.sum(axis=1) > 0).sum()),
                "collisions_in_episodes_with_violation": int((col & (viol.sum(axis=1) > 0)).sum()),
                "foes_flagged_by_monitor": int(r["flagged"].sum()),
                "by_foe_type": by_type,
            },
            "captured_steps": int(r["captured_steps"].sum()),
            "episodes_captured": int((r["captured_steps"] > 0).sum()),
            # in the capture set with no foe flagged: the guarantee says never
            "captured_unflagged_steps": int(r["captured_unflagged_steps"].sum()),
            "rest_in_open_zone_steps": int(r["rest_in_open_zone_steps"].sum()),
            "episodes_with_rest_in_open_zone": int((r["rest_in_open_zone_steps"] > 0).sum()),
            "delta_max_m": float(r["delta_max"].max()) if n else 0.0,
            "gap_exceeded_steps": int(r["gap_exceeded_steps"].sum()),
            "episodes_gap_exceeded": int((r["gap_exceeded_steps"] > 0).sum()),
            "episodes_ego_inconsistent": int(r["ego_inconsistent"].sum()),
            "episodes_initially_infeasible": int(r["initial_infeasible"].sum()),
            "control_seconds_per_step": float(r["control_seconds"].sum() / max(steps, 1)),
            "sumo_seconds_per_step": float(r["sumo_seconds"].sum() / max(steps, 1)),
        }
        if "junction_conflicts" in r:  # SUMO's own junction foes against the zones (a user's network)
            out["supervisors"][name]["junction_check"] = {
                "conflicts_reported": int(r["junction_conflicts"].sum()),
                "uncovered": int(r["junction_uncovered"].sum()),
                "unknown_foe": int(r["junction_unknown_foe"].sum()),
                "foe_distance_unknown": int(r["junction_foe_distance_unknown"].sum()),
                "max_beyond_m": float(r["junction_max_beyond_m"].max()) if n else 0.0,
            }
    if "hmhs" in res and "unaware" in res:
        a, b = res["hmhs"], res["unaware"]
        ok = a["crossed"] & b["crossed"] & ~a["collision"] & ~b["collision"]
        d = b["crossing_time"][ok] - a["crossing_time"][ok]
        both = ~a["collision"] & ~b["collision"]
        cens = {k: np.where(v["crossed"], v["crossing_time"], spec.duration)[both]
                for k, v in (("a", a), ("b", b))}
        out["intent_saves"] = {
            "episodes_crossed": {"hmhs": int(a["crossed"].sum()), "unaware": int(b["crossed"].sum())},
            "paired_censored_episodes": int(both.sum()),
            "crossing_time_saved_censored": _stats(cens["b"] - cens["a"]),
            "paired_episodes": int(ok.sum()),
            "crossing_time_saved": _stats(d),
            "share_faster": float((d > 1e-9).mean()) if d.size else None,
            "share_slower": float((d < -1e-9).mean()) if d.size else None,
            "override_steps_saved": int(b["override_steps"][ok].sum() - a["override_steps"][ok].sum()),
            "override_steps": {"hmhs": int(a["override_steps"][ok].sum()),
                               "unaware": int(b["override_steps"][ok].sum())},
        }
    if "hmhs" in res and "rss" in res:
        out["rss_comparison"] = rss_comparison(res["hmhs"], res["rss"], spec.duration)
    idx = np.concatenate([np.full(c["size"], c["index"]) for c in chunks])
    pos = np.concatenate([np.arange(c["size"]) for c in chunks])
    out["collision_episodes"] = {  # where to look: chunk index, position in the chunk, foe hit
        name: [{"chunk": int(idx[j]), "episode": int(pos[j]), "foe": int(r["collision_with"][j]) + 1,
                "foe_type": (types[int(foe_types[j, r["collision_with"][j]])]
                             if r["collision_with"][j] >= 0 else None),
                "flagged": r["flagged"][j].tolist(), "violation_steps": r["violation_steps"][j].tolist(),
                "captured_steps": int(r["captured_steps"][j])}
               for j in np.flatnonzero(r["collision"])[:50]]
        for name, r in res.items() if name != "none"
    }
    out["seconds"] = float(sum(c["seconds"] for c in chunks))
    out["cpu_seconds"] = float(sum(c["cpu_seconds"] for c in chunks))
    return out
