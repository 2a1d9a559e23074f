"""Take-over campaigns over recordings, on the campaign's chunks (``hmhs.campaign.runner.execute``)
and its store (``hmhs.campaign.store``: persisted chunks, resume, SHA-256 checks).

Episode ``i`` of a campaign is the i-th take-over candidate (file order, then vehicle id,
:func:`hmhs.integrations.commonroad.replay.takeover_candidates`). Every episode runs every
supervisor: ``hmhs-fitted`` (bands fitted from that recording, :func:`bands.fit_bands`, and
its detection window, :func:`bands.fit_window`),
``hmhs-paper`` (the paper's bands) and ``none`` (the desired input alone); on request
``hmhs-fitted-unaware`` (fitted bands, no detection: every estimate stays all modes). The replay is
deterministic: no seed enters it (``seed`` only satisfies the chunk layout). The specification
records every file's SHA-256, so a resume against changed data is refused.

Examples
--------
>>> from hmhs.integrations.commonroad.campaign import CLASS_CODES
>>> CLASS_CODES["rear-end by replayed follower"]
2
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmhs.campaign.runner import ChunkedSpec
from hmhs.errors import ConfigError, field_error
from hmhs.integrations.commonroad.replay import CLASSES

__all__ = ["CLASS_CODES", "CommonRoadCampaignSpec", "SUPERVISORS", "campaign_metrics", "candidates",
           "run_chunk"]

SUPERVISORS: tuple[str, ...] = ("hmhs-fitted", "hmhs-paper", "none", "hmhs-fitted-unaware")
#: What a campaign runs unless told otherwise.
DEFAULT_SUPERVISORS: tuple[str, ...] = SUPERVISORS[:3]
#: 0: no collision; then CLASSES in order from 1.
CLASS_CODES: dict[str, int] = {c: i + 1 for i, c in enumerate(CLASSES)}


@functools.lru_cache(maxsize=4)
def _recording(path: str, digest: str) -> Any:
    """Load and prepare a recording once per process (``digest`` keys the cache on content)."""
    from hmhs.integrations.commonroad.bands import accelerations, fit_bands, fit_window
    from hmhs.integrations.commonroad.reader import load
    from hmhs.integrations.commonroad.replay import prepare

    scenario = load(path)
    rec = prepare(scenario)
    return rec, fit_window(scenario, fit_bands(accelerations(scenario)))[0]


def file_digest(path: str) -> str:
    """SHA-256 of a scenario file (read through the checked reader)."""
    from hmhs.integrations.commonroad.reader import MAX_SCENARIO_BYTES
    from hmhs.safeio import read_regular

    return hashlib.sha256(read_regular(path, limit=MAX_SCENARIO_BYTES, field="SCENARIO",
                                       follow=True)).hexdigest()


def candidates(files: tuple[str, ...], digests: tuple[str, ...]) -> list[tuple[int, int]]:
    """``(file index, vehicle id)`` of every take-over episode, in campaign order."""
    from hmhs.integrations.commonroad.replay import takeover_candidates

    out = []
    for i, (f, d) in enumerate(zip(files, digests, strict=True)):
        rec, _ = _recording(f, d)
        out += [(i, e) for e in takeover_candidates(rec)]
    return out


@dataclass(frozen=True)
class CommonRoadCampaignSpec(ChunkedSpec):
    """What a take-over campaign runs: every candidate of ``files`` (``episodes`` of them, the
    count is part of the specification), ``chunk_size`` per chunk."""

    files: tuple[str, ...]
    digests: tuple[str, ...]
    episodes: int
    chunk_size: int = 10
    seed: int = 0
    supervisors: tuple[str, ...] = DEFAULT_SUPERVISORS

    def __post_init__(self) -> None:
        self._check_chunking()
        if len(self.files) != len(self.digests) or not self.files:
            raise field_error(ConfigError, "files", "must be one or more files with one digest each",
                              len(self.files))
        bad = [s for s in self.supervisors if s not in SUPERVISORS]
        if bad or not self.supervisors:
            raise field_error(ConfigError, "supervisors", f"must be names from {list(SUPERVISORS)}",
                              tuple(self.supervisors))


def run_chunk(spec: CommonRoadCampaignSpec, index: int) -> dict[str, Any]:
    """Episodes ``[index * chunk_size, ...)`` of the campaign, every supervisor (module docstring)."""
    from hmhs.integrations.commonroad.model import PAPER_BANDS
    from hmhs.integrations.commonroad.replay import run_takeover

    todo = candidates(spec.files, spec.digests)
    lo = index * spec.chunk_size
    rows = todo[lo:lo + spec.chunk_size]
    ep = {"file": np.array([r[0] for r in rows], dtype=np.int64),
          "ego": np.array([r[1] for r in rows], dtype=np.int64)}
    results: dict[str, dict[str, np.ndarray]] = {}
    for name in spec.supervisors:
        cols: dict[str, list[Any]] = {k: [] for k in (
            "collision", "class", "with", "collision_time", "hit_flagged", "hit_inside_model", "completed",
            "time", "recorded_time", "overrides", "steps", "agents", "flagged_agents", "estimate_fallbacks")}
        for fi, ego in rows:
            rec, fitted = _recording(spec.files[fi], spec.digests[fi])
            bands = PAPER_BANDS if name == "hmhs-paper" else fitted  # none: for the inside-model check
            e = run_takeover(rec, ego, supervisor="none" if name == "none" else "hmhs", bands=bands,
                             detect=name != "hmhs-fitted-unaware")
            cols["collision"].append(e.collision)
            cols["class"].append(0 if e.collision_class is None else CLASS_CODES[e.collision_class])
            cols["with"].append(-1 if e.collision_with is None else e.collision_with)
            cols["collision_time"].append(np.nan if e.collision_time is None else e.collision_time)
            cols["hit_flagged"].append(e.hit_flagged)
            cols["hit_inside_model"].append(e.hit_inside_model)
            cols["completed"].append(e.completed)
            cols["time"].append(np.nan if e.time is None else e.time)
            cols["recorded_time"].append(e.recorded_time)
            cols["overrides"].append(e.overrides)
            cols["steps"].append(e.steps)
            cols["agents"].append(e.agents)
            cols["flagged_agents"].append(e.flagged_agents)
            cols["estimate_fallbacks"].append(e.estimate_fallbacks)
        results[name] = {k: np.asarray(v) for k, v in cols.items()}
    return {"episode": ep, "results": results}


def campaign_metrics(spec: CommonRoadCampaignSpec, chunks: list[dict[str, Any]]) -> dict[str, Any]:
    """Totals per supervisor and per recording: collisions by class, overrides, completion,
    time lost against the recorded driver (completed episodes)."""
    file_idx = np.concatenate([c["episode"]["file"] for c in chunks])
    out: dict[str, Any] = {"episodes": int(spec.episodes), "files": [str(f) for f in spec.files],
                           "supervisors": {}}
    for name in spec.supervisors:
        r = {k: np.concatenate([c["results"][name][k] for c in chunks]) for k in chunks[0]["results"][name]}
        per_file = {}
        for fi in range(len(spec.files)):
            m = file_idx == fi
            per_file[str(fi)] = _totals({k: v[m] for k, v in r.items()})
        out["supervisors"][name] = {"all": _totals(r), "per_file": per_file}
    return out


def _totals(r: dict[str, np.ndarray]) -> dict[str, Any]:
    n = int(len(r["collision"]))
    by_class = {c: int(np.sum(r["class"] == code)) for c, code in CLASS_CODES.items()}
    zone = r["class"] == CLASS_CODES[CLASSES[0]]
    done = r["completed"].astype(bool) & ~r["collision"].astype(bool)
    lost = (r["time"] - r["recorded_time"])[done]
    steps = int(np.sum(r["steps"]))
    return {
        "episodes": n, "collisions": int(np.sum(r["collision"])), "by_class": by_class,
        "zone_collisions_hit_inside_model": int(np.sum(zone & r["hit_inside_model"].astype(bool))),
        "completed": int(np.sum(done)), "override_steps": int(np.sum(r["overrides"])), "steps": steps,
        "override_share": float(np.sum(r["overrides"]) / max(steps, 1)),
        "time_lost_median": float(np.median(lost)) if lost.size else None,
        "time_lost_mean": float(np.mean(lost)) if lost.size else None,
        "flagged_agents": int(np.sum(r["flagged_agents"])), "agents": int(np.sum(r["agents"])),
        "estimate_fallbacks": int(np.sum(r["estimate_fallbacks"])),
    }
