"""``hmhs shield evaluate``: policies with and without the Gymnasium safety shield.

Episodes are split into chunks as in the campaigns (:func:`hmhs.campaign.runner.execute`, Dask
``LocalCluster`` for ``--workers N``): chunk ``i`` draws its episode seeds from
``chunk_seed(seed, i)``, and every episode is run once per (policy, variant) on the same
environment seed (the same initial traffic). Policies: random and aggressive (always the fastest
action). Variants (:data:`VARIANTS`): ``none`` (unshielded: the shield only observes, classifies
crashes and counts the steps it would have overridden), ``worst-case`` (observation only, every
route the first observation allows), ``estimator`` (observation only, routes estimated; the
shield's default) and ``oracle`` (routes read from the simulator); ``rss`` (not in the default
set, needs ``hmhs[rss]``) is RSS's proper response on the same observation
(:class:`hmhs.integrations.rss.highway.RssShield`). The random policy draws its
desired actions from the episode seed, so every run of it sees the same desired sequence, and
the variants are compared paired on the same episodes.
"""

from __future__ import annotations

import io
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hmhs.app.output import json_text, save_figure, write_file
from hmhs.campaign.runner import ChunkedSpec
from hmhs.errors import ConfigError, field_error

POLICIES = ("random", "aggressive")
#: variant name -> ShieldSettings of its shield (``none``: unshielded, the shield observes);
#: the ``oracle-*`` variants are ablations, not sound shields: each removes one part of the
#: oracle's model (the vehicles that may appear later; the drivers' acceleration bands, narrowed
#: to a sixth or to none, i.e. constant speed; the plans after the first period) to measure what
#: that part costs; ``clairvoyant`` is no shield but the upper bound of :func:`clairvoyant_episode`
VARIANTS = {"none": {"intent": "estimated"}, "worst-case": {"intent": "worst-case"},
            "estimator": {"intent": "estimated"}, "oracle": {"intent": "oracle"},
            "oracle-no-spawns": {"intent": "oracle", "spawn_sigmas": None},
            "oracle-narrow-bands": {"intent": "oracle", "band_scale": 1.0 / 6.0},
            "oracle-constant-speed": {"intent": "oracle", "band_scale": 0.0},
            "oracle-one-step": {"intent": "oracle", "one_step": True},
            "clairvoyant": None,
            # RSS's proper response (hmhs[rss]) on the observation of the estimator variant
            "rss": {"intent": "estimated"}}
DEFAULT_VARIANTS = ("none", "worst-case", "estimator", "oracle")
#: paired comparisons reported, (a, b): arrival and reward of a minus b
COMPARISONS = (("oracle", "estimator"), ("estimator", "worst-case"), ("estimator", "none"),
               ("oracle", "none"), ("worst-case", "none"), ("oracle-no-spawns", "oracle"),
               ("oracle-narrow-bands", "oracle"), ("oracle-constant-speed", "oracle"),
               ("oracle-one-step", "oracle"),
               ("clairvoyant", "none"), ("clairvoyant", "estimator"),
               ("estimator", "rss"), ("oracle", "rss"), ("rss", "none"))
MODELLED = ("modelled: shield off", "model violation", "model violation in the crash step",
            "no admissible action", "unexplained")


@dataclass(frozen=True)
class ShieldEvalSpec(ChunkedSpec):
    """What ``hmhs shield evaluate`` runs (episodes, seed, chunking, environment id)."""

    episodes: int
    seed: int = 0
    chunk_size: int = 25
    env_id: str = "intersection-v2"
    variants: tuple = DEFAULT_VARIANTS

    def __post_init__(self) -> None:
        self._check_chunking()
        variants = tuple(self.variants)
        if not variants or len(set(variants)) != len(variants) or any(v not in VARIANTS for v in variants):
            names = ", ".join(VARIANTS)
            raise field_error(ConfigError, "--variants", f"must be distinct names among {names}",
                              ",".join(map(str, variants)))
        object.__setattr__(self, "variants", variants)



#: the environments the evaluation runs, with the configuration it applies: intersection-v1's
#: default action steers (the shield filters longitudinal actions only), so it runs with the
#: longitudinal continuous action, where the ego drives straight across (destination o2)
ENVIRONMENTS = {
    "intersection-v0": {},
    "intersection-v1": {"action": {"type": "ContinuousAction", "longitudinal": True, "lateral": False},
                        "destination": "o2"},
    "intersection-v2": {},
}


def _make_env(env_id: str, render: bool = False):
    # pygame without a display; not "dummy": highway-env switches its renderer off for that one
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    import warnings

    import gymnasium as gym
    import highway_env  # noqa: F401  (registers the environments)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = gym.make(env_id, render_mode="rgb_array" if render else None)
    if ENVIRONMENTS.get(env_id):
        env.unwrapped.configure(ENVIRONMENTS[env_id])
    return env


def _shield(name: str, env_id: str):
    """The wrapped environment of variant ``name`` (``none`` observes with the default shield)."""
    from hmhs.integrations.gymnasium import SafetyShield, ShieldSettings

    settings = ShieldSettings(**VARIANTS[name])
    if name == "rss":
        from hmhs.integrations.rss.highway import RssShield

        return RssShield(_make_env(env_id), settings)
    return SafetyShield(_make_env(env_id), settings, enforce=name != "none")


def _policy_action(policy: str, env, rng: np.random.Generator):
    space = env.action_space
    if policy == "aggressive":  # always the fastest action
        return 2 if hasattr(space, "n") else np.ones(space.shape, dtype=np.float32)
    if hasattr(space, "n"):
        return int(rng.integers(space.n))
    return rng.uniform(-1, 1, size=space.shape).astype(np.float32)


def run_episode(env, policy: str, seed: int, frames: list | None = None, *,
                deviation: bool = False) -> dict[str, Any]:
    """One episode of ``policy`` on ``env`` (a :class:`SafetyShield`) from environment ``seed``.

    With ``deviation``, the row also holds ``abs_du``: the sum over the steps of ``|a - a_d|``,
    the commanded accelerations (m/s²) of the applied and the desired action
    (:meth:`SafetyShield.commanded_accelerations`; 0 where the desired action is applied).
    """
    rng = np.random.default_rng(seed)
    _, info = env.reset(seed=int(seed))
    u = env.unwrapped
    period = 1.0 / u.config["policy_frequency"]
    out = {
        "reward": 0.0,
        "steps": 0,
        "overrides": 0,
        "no_admissible": 0,
        "violations": 0,
        "env_seconds": 0.0,
        "shield_seconds": 0.0,
        "arrived": False,
        "time_to_goal": np.nan,
        "crashed": False,
        "crash": "",
        "min_margin": np.inf,
    }
    if deviation:
        out["abs_du"] = 0.0
    if frames is not None:
        frames.append((env.render(), 0.0, None, None, False))
    done = False
    while not done:
        desired = _policy_action(policy, env, rng)
        _, reward, terminated, truncated, info = env.step(desired)
        sh = info["shield"]
        out["reward"] += float(reward)
        out["steps"] += 1
        out["overrides"] += int(sh["overridden"])
        out["no_admissible"] += int(not sh["admissible"])
        out["violations"] += len(sh["violations"])
        out["env_seconds"] += env.env_seconds
        out["shield_seconds"] += env.decision_seconds
        if deviation and env.enforce and sh["overridden"]:
            a_des, a_app = env.last_accelerations
            out["abs_du"] += abs(a_app - a_des) if np.isfinite(a_des) else 0.0
        if np.isfinite(sh["margin"]):
            out["min_margin"] = min(out["min_margin"], sh["margin"])
        if frames is not None:
            frames.append(
                (env.render(), out["steps"] * period, sh["desired"], sh["applied"], sh["overridden"])
            )
        if not out["arrived"] and u.has_arrived(u.vehicle):
            out["arrived"] = True
            out["time_to_goal"] = out["steps"] * period
        if u.vehicle.crashed:
            out["crashed"] = True
            out["crash"] = "|".join(sorted({c for c, _ in env.classify_crash()}))
        done = terminated or truncated
    return out


#: environment steps the clairvoyant search may simulate per episode
CLAIRVOYANT_BUDGET = 150


def clairvoyant_episode(
    env_id: str, policy: str, seed: int, budget: int = CLAIRVOYANT_BUDGET
) -> dict[str, Any]:
    """The best outcome an agent knowing the future could reach in episode ``seed`` (an upper bound).

    Depth-first search over action sequences on copies of the environment (``copy.deepcopy``
    of the unwrapped environment after ``reset(seed)``: the same traffic and the same random
    draws as the other variants), trying the policy's own desired action first at every step
    (the same desired sequence as :func:`run_episode` draws), then the others; the first
    sequence that arrives without a crash is taken. ``budget`` bounds the simulated steps; when
    no arrival is found within it, the crash-free sequence that went furthest is reported (or a
    crash when every one crashed). A sequence whose ego can no longer reach the arrival point
    before the time limit at its top speed is not continued. ``overrides`` counts the steps that
    deviate from the desired action. An upper bound on arrival for any shield of the same policy
    when the search is complete: an arrival found is reachable, and no arrival after a complete
    search means none is; ``search_exhausted`` marks an episode where the budget ran out first
    (arrival unknown), so the clairvoyant arrival rate lies between the arrivals found and the
    arrivals found plus the exhausted episodes. Its crash outcome is not a bound (where no
    arrival exists the search stops early).
    """
    import copy

    env = _make_env(env_id)
    rng = np.random.default_rng(seed)
    env.reset(seed=int(seed))
    u = env.unwrapped
    period = 1.0 / u.config["policy_frequency"]
    horizon = int(np.ceil(u.config["duration"] / period)) + 1
    desired = [_policy_action(policy, env, rng) for _ in range(horizon)]
    space = env.action_space
    if hasattr(space, "n"):
        options = [list(dict.fromkeys([int(d)] + sorted(range(space.n), reverse=True))) for d in desired]
    else:
        grid = [np.full(space.shape, x, dtype=np.float32) for x in (1.0, 0.5, 0.0, -0.5, -1.0)]
        options = [[d] + grid for d in desired]
    used = 0
    best: dict[str, Any] = {"steps": -1}
    # pruning: a sequence whose ego cannot reach the arrival point before the time limit even at
    # its top speed is not continued (the ego's own route; highway-env's has_arrived: 25 m into
    # the exit lane)
    from hmhs.integrations.gymnasium.geometry import Path as LanePath

    route = list(getattr(u.vehicle, "route", None) or [u.vehicle.lane_index])
    if route[-1][0].startswith("il"):
        ego_path = LanePath.from_route(u.road.network, route)
        goal = ego_path.length - ego_path.lanes[-1].length + 25.0
    else:
        ego_path, goal = None, np.inf
    from hmhs.integrations.gymnasium.plans import MetaActionEgo

    ego = u.vehicle
    n_sub = int(u.config["simulation_frequency"] // u.config["policy_frequency"])
    model = (MetaActionEgo(tuple(float(x) for x in ego.target_speeds), 1.0 / float(ego.KP_A),
                           1.0 / u.config["simulation_frequency"], n_sub)
             if hasattr(ego, "target_speeds") else None)
    top = float(max(getattr(ego, "target_speeds", [40.0])))

    def hopeless(state) -> bool:
        if ego_path is None:
            return False
        s, _, _ = ego_path.locate(state.vehicle.position)
        v = float(state.vehicle.speed)
        periods = int(round((u.config["duration"] - state.time) / period))
        if periods <= 0:
            return s < goal
        if model is not None:  # the furthest it can get: FASTER for every remaining period
            sp = model.speeds(v, float(state.vehicle.target_speed), ("FASTER",), "FASTER", periods)[0]
            reach = model.h * (v + float(np.sum(sp[:-1])))
        else:
            reach = max(top, v) * periods * period
        # path progress per unit speed is at most 1.08 (rho_ego of the shield), plus 1 m of slack
        return s + 1.08 * reach + 1.0 < goal

    def search(state, k: int, reward: float, deviations: int) -> dict[str, Any] | None:
        nonlocal used, best
        for j, a in enumerate(options[k]):
            if used >= budget:
                return None
            nxt = copy.deepcopy(state)
            _, r, term, trunc, _ = nxt.step(a)
            used += 1
            row = {"reward": reward + float(r), "steps": k + 1, "overrides": deviations + int(j > 0),
                   "arrived": bool(nxt.has_arrived(nxt.vehicle)), "crashed": bool(nxt.vehicle.crashed)}
            if row["arrived"] and not row["crashed"]:
                return row
            if row["crashed"]:
                if best["steps"] < 0:
                    best = dict(row, crash="clairvoyant: every sequence crashed")
                continue
            if best.get("crash") or row["steps"] > best["steps"]:
                best = dict(row)  # the crash-free sequence that went furthest
            if term or trunc or hopeless(nxt):
                continue
            found = search(nxt, k + 1, row["reward"], row["overrides"])
            if found is not None:
                return found
        return None

    found = search(u, 0, 0.0, 0)
    env.close()
    r = found or best
    return {
        "reward": r["reward"], "steps": r["steps"], "overrides": r["overrides"], "no_admissible": 0,
        "violations": 0, "env_seconds": 0.0, "shield_seconds": 0.0, "arrived": r["arrived"],
        "time_to_goal": r["steps"] * period if r["arrived"] else np.nan, "crashed": r["crashed"],
        "crash": r.get("crash", "") if r["crashed"] else "", "min_margin": np.inf, "search_steps": used,
        "search_exhausted": bool(found is None and used >= budget),
    }


def run_chunk(spec: ShieldEvalSpec, index: int) -> dict[str, Any]:
    """Chunk ``index``: its episodes, each under every (policy, shield) variant (a Dask task)."""
    from hmhs.campaign.runner import chunk_seed

    start, cpu = time.perf_counter(), time.process_time()
    seed = chunk_seed(spec.seed, index)
    n = spec.chunk_sizes()[index]
    seeds = np.random.default_rng(seed).integers(0, 2**31 - 1, size=n)
    envs = {name: _shield(name, spec.env_id) for name in spec.variants if name != "clairvoyant"}
    # |u - u_d| is part of the comparison with rss (rows of other runs keep their fields)
    deviation = "rss" in spec.variants
    rows = []
    for k, s in enumerate(seeds):
        for policy in POLICIES:
            for name in spec.variants:
                if name == "clairvoyant":
                    r = clairvoyant_episode(spec.env_id, policy, int(s))
                else:
                    r = run_episode(envs[name], policy, int(s), deviation=deviation)
                r.update(policy=policy, variant=name, shield=name not in ("none", "clairvoyant"),
                         episode=int(index * spec.chunk_size + k), seed=int(s))
                rows.append(r)
    for env in envs.values():
        env.close()
    return {
        "index": index,
        "seed": seed,
        "rows": rows,
        "seconds": time.perf_counter() - start,
        "cpu_seconds": time.process_time() - cpu,
    }


@dataclass(frozen=True)
class _ChunkJob:
    spec: ShieldEvalSpec
    folder: str


def _chunk_file(folder: Path, index: int) -> Path:
    return Path(folder) / "chunks" / f"chunk-{index:05d}.json"


def run_chunk_to_file(job: _ChunkJob, index: int) -> dict[str, Any]:
    """Run chunk ``index`` unless its file exists; write it atomically (resume after a stop)."""
    path = _chunk_file(Path(job.folder), index)
    if path.exists():
        return json.loads(path.read_text())
    result = run_chunk(job.spec, index)
    write_file(path, json_text(result, indent=None))
    return result


def metrics(rows: list[dict[str, Any]], variants: tuple = DEFAULT_VARIANTS) -> dict[str, Any]:
    """Metrics per (policy, variant) and paired comparisons from the episode rows (module docstring).

    Rates carry two-sided 95 % Clopper-Pearson intervals; the paired comparisons
    (:data:`COMPARISONS`, those whose variants both ran) give the mean per-episode difference of
    arrival and reward with a paired bootstrap interval (:func:`hmhs.campaign.stats.paired_difference`).
    """
    from hmhs.campaign.stats import clopper_pearson_interval, clopper_pearson_upper, paired_difference

    out: dict[str, Any] = {}
    by = {(p, v): sorted((r for r in rows if r["policy"] == p and r.get("variant") == v),
                         key=lambda r: r["episode"])
          for p in POLICIES for v in variants}
    for (policy, variant), rs in by.items():
        n = len(rs)
        if n == 0:
            continue
        crashed = np.array([r["crashed"] for r in rs])
        classes: dict[str, int] = {}
        modelled = 0
        for r in rs:
            if r["crashed"]:
                for c in r["crash"].split("|"):
                    classes[c] = classes.get(c, 0) + 1
                modelled += any(c in MODELLED for c in r["crash"].split("|"))
        steps = sum(r["steps"] for r in rs)
        arrived = np.array([r["arrived"] for r in rs])
        ttg = np.array([r["time_to_goal"] for r in rs], dtype=float)
        out[f"{policy}/{variant}"] = {
            "episodes": n,
            "crashes": int(crashed.sum()),
            "crash_rate": float(crashed.mean()),
            "crash_rate_ci95": list(clopper_pearson_interval(int(crashed.sum()), n)),
            "crashes_modelled": int(modelled),
            "crash_rate_modelled": modelled / n,
            "crash_rate_modelled_upper95": clopper_pearson_upper(int(modelled), n),
            "crashes_not_modelled": int(crashed.sum() - modelled),
            "crash_classes": classes,
            "steps": int(steps),
            "override_rate": sum(r["overrides"] for r in rs) / steps,
            "no_admissible_rate": sum(r["no_admissible"] for r in rs) / steps,
            "violation_records": int(sum(r["violations"] for r in rs)),
            "reward_mean": float(np.mean([r["reward"] for r in rs])),
            "arrival_rate": float(arrived.mean()),
            "arrival_rate_ci95": list(clopper_pearson_interval(int(arrived.sum()), n)),
            # the clairvoyant search: arrival unknown where its budget ran out
            "search_exhausted": int(sum(bool(r.get("search_exhausted")) for r in rs)),
            "crash_free_arrivals": int(np.sum(arrived & ~crashed)),
            "time_to_goal_mean": float(np.nanmean(ttg)) if arrived.any() else None,
            "env_ms_per_step": 1e3 * sum(r["env_seconds"] for r in rs) / steps,
            "shield_ms_per_step": 1e3 * sum(r["shield_seconds"] for r in rs) / steps,
        }
        if all("abs_du" in r for r in rs):
            out[f"{policy}/{variant}"]["mean_abs_du"] = sum(r["abs_du"] for r in rs) / steps
    for policy in POLICIES:
        for va, vb in COMPARISONS:
            a, b = by.get((policy, va), []), by.get((policy, vb), [])
            if len(a) < 2 or len(a) != len(b):
                continue
            both = [(x["time_to_goal"], y["time_to_goal"]) for x, y in zip(a, b, strict=True)
                    if x["arrived"] and y["arrived"]]
            arr = paired_difference(np.array([x["arrived"] for x in a], float),
                                    np.array([y["arrived"] for y in b], float))
            rew = paired_difference(np.array([x["reward"] for x in a]), np.array([y["reward"] for y in b]))
            out[f"{policy}/{va}-vs-{vb}"] = {
                "arrival_difference": arr.to_dict(),
                "reward_difference": rew.to_dict(),
                "time_to_goal_difference_mean": float(np.mean([x - y for x, y in both])) if both else None,
                "episodes_both_arrived": len(both),
            }
    if {"estimator", "rss"} <= set(variants):
        for policy in (*POLICIES, "all"):
            pols = POLICIES if policy == "all" else (policy,)
            a = [r for p in pols for r in by.get((p, "estimator"), [])]
            b = [r for p in pols for r in by.get((p, "rss"), [])]
            if len(a) >= 2 and len(a) == len(b):
                out[f"{policy}/rss_comparison"] = rss_comparison(a, b)
    return out


def rss_comparison(hmhs: list[dict[str, Any]], rss: list[dict[str, Any]]) -> dict[str, Any]:
    """The claim ``hmhs overrides less than rss at no more collisions`` on paired episode rows
    (the ``estimator`` variant against ``rss``, same policy and seed, in the same order).

    Two paired checks (:func:`hmhs.campaign.stats.ordering_check`): the per-episode share of
    overridden steps of hmhs is below rss's (strict), and hmhs's crash indicator is at most
    rss's. ``holds`` when both hold, ``contradicted`` when either is, ``not significant``
    otherwise. Also paired: mean |a - a_d| per step, arrival, and the time to the goal on the
    episodes both arrived.
    """
    from hmhs.campaign.runner import RSS_CLAIM
    from hmhs.campaign.stats import ordering_check, paired_difference

    def col(rows, f):
        return np.array([f(r) for r in rows], dtype=float)

    share = (col(hmhs, lambda r: r["overrides"] / max(r["steps"], 1)),
             col(rss, lambda r: r["overrides"] / max(r["steps"], 1)))
    crash = col(hmhs, lambda r: r["crashed"]), col(rss, lambda r: r["crashed"])
    ov, co = "estimator<rss (override step share)", "estimator<=rss (crashes)"
    checks = {ov: ordering_check(*share, strict=True), co: ordering_check(*crash, strict=False)}
    if all("abs_du" in r for r in hmhs + rss):
        du = (col(hmhs, lambda r: r["abs_du"] / max(r["steps"], 1)),
              col(rss, lambda r: r["abs_du"] / max(r["steps"], 1)))
        checks["estimator<rss (mean |a-a_d|)"] = ordering_check(*du, strict=True)
    both = [(x["time_to_goal"], y["time_to_goal"]) for x, y in zip(hmhs, rss, strict=True)
            if x["arrived"] and y["arrived"]]
    if len(both) >= 2:
        t = np.array(both, dtype=float)
        checks["estimator<rss (time to goal, both arrived)"] = ordering_check(t[:, 0], t[:, 1], strict=True)
    parts = (checks[ov]["status"], checks[co]["status"])
    status = ("contradicted" if "contradicted" in parts else
              "holds" if parts == ("holds", "holds") else "not significant")
    arr = paired_difference(col(hmhs, lambda r: r["arrived"]), col(rss, lambda r: r["arrived"]))
    return {"claim": RSS_CLAIM, "status": status, "episodes": len(hmhs),
            "crashes": {"estimator": int(crash[0].sum()), "rss": int(crash[1].sum()),
                        "rss_only": int(np.sum((crash[1] > 0) & (crash[0] == 0))),
                        "estimator_only": int(np.sum((crash[0] > 0) & (crash[1] == 0)))},
            "arrival_difference": arr.to_dict(), "episodes_both_arrived": len(both), "checks": checks}


def summary_table(m: dict[str, Any]) -> str:
    """Markdown tables of :func:`metrics`: one row per (policy, variant), then the paired comparisons."""
    lines = [
        "| policy | variant | episodes | crash rate (95% CI) | crashes vs modelled (95% upper) "
        "| not modelled | override rate | reward | arrival rate (95% CI) | time to goal [s] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for policy in POLICIES:
        for variant in VARIANTS:
            r = m.get(f"{policy}/{variant}")
            if r is None:
                continue
            ttg = "-" if r["time_to_goal_mean"] is None else f"{r['time_to_goal_mean']:.2f}"
            # unshielded: the shield only observes; its rate is what it would have overridden
            shield = variant != "none"
            rate = f"{r['override_rate']:.3f}" if shield else f"0 (would: {r['override_rate']:.3f})"
            lo, hi = r["crash_rate_ci95"]
            alo, ahi = r["arrival_rate_ci95"]
            lines.append(
                f"| {policy} | {variant} | {r['episodes']} | {r['crash_rate']:.3f} [{lo:.3f}, {hi:.3f}] | "
                f"{r['crashes_modelled']} (≤ {r['crash_rate_modelled_upper95']:.3g}) | "
                f"{r['crashes_not_modelled']} | {rate} | {r['reward_mean']:.3f} | "
                f"{r['arrival_rate']:.3f} [{alo:.3f}, {ahi:.3f}] | {ttg} |"
            )
    lines.append("")
    lines.append("none: the agent's actions are applied as chosen; the shield only observes, and "
                 "'would' is the share of steps where it would have overridden them.")
    for policy in POLICIES:
        r = m.get(f"{policy}/clairvoyant")
        if r is not None:
            lines.append(f"clairvoyant ({policy}): arrival found in {r['arrival_rate']:.3f} of the "
                         f"episodes; the search ran out of budget in {r['search_exhausted']} (arrival "
                         "unknown there); its override rate is the share of steps that deviate from "
                         "the policy.")
    for k, v in m.items():
        if k.endswith("/rss_comparison"):
            c = v["checks"]
            lines.append(f"rss ({k.split('/')[0]} policy): claim '{v['claim']}' {v['status']} on "
                         f"{v['episodes']} paired episodes; "
                         + "; ".join(f"{name} {x['mean_difference']:+.4f} ({x['ci'][0]:+.4f}, "
                                     f"{x['ci'][1]:+.4f}) {x['status']}" for name, x in c.items()) + ".")
    pairs = [(k, v) for k, v in m.items() if "-vs-" in k]
    if pairs:
        lines += ["", "| policy | comparison | arrival difference (95% CI, paired) "
                  "| reward difference (95% CI) |", "|---|---|---|---|"]
        for k, v in pairs:
            policy, comp = k.split("/", 1)
            a, r = v["arrival_difference"], v["reward_difference"]
            lines.append(f"| {policy} | {comp.replace('-vs-', ' - ')} | {a['mean_difference']:+.3f} "
                         f"({a['ci'][0]:+.3f}, {a['ci'][1]:+.3f}) | {r['mean_difference']:+.3f} "
                         f"({r['ci'][0]:+.3f}, {r['ci'][1]:+.3f}) |")
    return "\n".join(lines) + "\n"


def variants_figure(m: dict[str, Any], out: Path) -> Path:
    """Arrival and crash rate per (policy, variant) with their 95 % Clopper-Pearson intervals."""
    import matplotlib.pyplot as plt

    from hmhs.campaign.stats import clopper_pearson_interval

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, what, title in ((axes[0], "arrival_rate", "arrival within the episode"),
                            (axes[1], "crash_rate", "crash (any partner)")):
        top = 0.0
        for j, policy in enumerate(POLICIES):
            # the clairvoyant search bounds arrival only; its interval reaches up to the episodes
            # whose search ran out of budget
            names = [v for v in VARIANTS
                     if f"{policy}/{v}" in m and (what == "arrival_rate" or v != "clairvoyant")]
            y = np.arange(len(names)) + (0.18 if j == 0 else -0.18)
            val = np.array([m[f"{policy}/{v}"][what] for v in names])
            ci = np.array([m[f"{policy}/{v}"][what + "_ci95"] for v in names])
            for i, v in enumerate(names):
                r = m[f"{policy}/{v}"]
                if v == "clairvoyant" and r["search_exhausted"]:
                    k = round(r["arrival_rate"] * r["episodes"]) + r["search_exhausted"]
                    ci[i, 1] = clopper_pearson_interval(int(k), r["episodes"])[1]
            ax.errorbar(val, y, xerr=[val - ci[:, 0], ci[:, 1] - val], fmt="o" if j == 0 else "s",
                        capsize=3, label=f"{policy} policy")
            ax.set_yticks(np.arange(len(names)), names)
            top = max(top, float(ci[:, 1].max()) if len(names) else 0.0)
        # rates of a few per cent on a 0-1 axis would hide their intervals: zoom to the data
        lim = 1.02 if top > 0.5 else max(0.05, 1.15 * top)
        ax.set_xlim(-0.02 * lim, lim)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("rate per episode (95% Clopper-Pearson)")
        ax.grid(axis="x", alpha=0.3)
    for ax in axes:  # the variants top to bottom in VARIANTS' order, in both panels
        ax.invert_yaxis()
    # below the panels, where it hides no interval
    fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=2, fontsize=8)
    n = max(r["episodes"] for k, r in m.items() if isinstance(r, dict) and "episodes" in r)
    spec = m.get("spec", {})
    fig.suptitle(f"{spec.get('env_id', '')}: arrival and crash rate per shield variant, "
                 f"{n} paired episodes (seed {spec.get('seed', '')})", fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return save_figure(fig, out, dpi=110)


class _FixedCamera:
    """A viewer target at the junction's centre (highway-env centres its view on it)."""

    position = np.zeros(2)


def render_episode(env_id: str, seed: int, policy: str, out: Path, count: int = 6) -> list[Path]:
    """Render one shielded episode offscreen: a PNG strip of ``count`` frames and an animated GIF."""
    import matplotlib.pyplot as plt
    from PIL import Image

    from hmhs.integrations.gymnasium import SafetyShield

    raw = _make_env(env_id, render=True)
    env = SafetyShield(raw)
    env.reset(seed=int(seed))
    env.render()  # creates the viewer; its camera then stays on the junction, not on the ego
    raw.unwrapped.viewer.observer_vehicle = _FixedCamera()
    frames: list = []
    result = run_episode(env, policy, seed, frames)
    env.close()
    labels = ("SLOWER", "IDLE", "FASTER")

    def name(a):
        return labels[int(a)] if isinstance(a, (int, np.integer)) else f"{float(np.ravel(a)[0]):+.2f}"

    pick = np.unique(np.linspace(0, len(frames) - 1, min(count, len(frames))).round().astype(int))
    cols = min(3, len(pick))
    rows = -(-len(pick) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 5.0 * rows), squeeze=False,
                             gridspec_kw={"hspace": 0.45})
    for ax in axes.flat[len(pick):]:
        ax.axis("off")
    for ax, i in zip(axes.flat, pick, strict=False):
        img, t, desired, applied, overridden = frames[i]
        ax.imshow(img)
        ax.set_xticks([])
        ax.set_yticks([])
        if desired is None:
            ax.set_title(f"t = {t:.0f} s (start)", fontsize=9)
        else:
            verdict = f"shield: {name(applied)}" if overridden else "shield: accepted"
            ax.set_title(
                f"t = {t:.0f} s\nagent: {name(desired)}\n{verdict}",
                fontsize=9,
                color="firebrick" if overridden else "black",
            )
    outcome = "crashed" if result["crashed"] else ("arrived" if result["arrived"] else "time limit")
    fig.suptitle(
        f"{env_id}, {policy} policy with the hmhs shield (seed {seed}): {outcome}. "
        "\nControlled vehicle green, the other vehicles blue; fixed camera on the junction; "
        "the frames are the policy steps shown.",
        fontsize=10,
    )
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.02, top=0.86)
    strip = save_figure(fig, out / "shield_episode.png", dpi=110)
    gif = out / "shield_episode.gif"
    images = [Image.fromarray(f[0]) for f in frames]
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=700, loop=0)
    write_file(gif, buf.getvalue())
    return [strip, gif]


def evaluate(
    episodes: int,
    *,
    workers: int = 0,
    out: str,
    seed: int = 0,
    chunk_size: int = 25,
    env_id: str = "intersection-v2",
    variants: tuple = DEFAULT_VARIANTS,
    render: bool = True,
    progress: bool = True,
) -> dict[str, Any]:
    """Body of ``hmhs shield evaluate``: run, then write metrics.json, episodes.jsonl, summary.md, figures.

    ``provenance.json`` (:func:`hmhs.provenance.collect`) is written before the first chunk
    (status "running") and again at the end (status "complete", outputs).
    """
    from hmhs.app.output import output_folder
    from hmhs.campaign.runner import execute

    if env_id not in ENVIRONMENTS:
        raise field_error(ConfigError, "--env", f"must be one of {', '.join(ENVIRONMENTS)}", env_id)
    spec = ShieldEvalSpec(episodes=episodes, seed=seed, chunk_size=chunk_size, env_id=env_id,
                          variants=tuple(variants))
    if "rss" in spec.variants:
        if env_id == "intersection-v1":
            raise field_error(ConfigError, "--variants",
                              "rss needs the discrete meta-actions of intersection-v0 or -v2, "
                              "not intersection-v1's continuous action", "rss")
        import importlib.util

        if importlib.util.find_spec("ad_rss") is None:
            raise field_error(ConfigError, "hmhs[rss]",
                              "the rss variant needs the ad-rss library (pip install 'hmhs[rss]')")
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 0:
        raise field_error(ConfigError, "--workers", "must be an integer >= 0", workers)
    try:
        import highway_env  # noqa: F401
    except ImportError:
        raise field_error(
            ConfigError, "hmhs[gym]", "highway-env is not installed (pip install 'hmhs[gym]')"
        ) from None
    folder = output_folder(out)
    start = time.perf_counter()
    load0 = os.getloadavg()
    (folder / "chunks").mkdir(exist_ok=True)
    manifest = folder / "chunks" / "spec.json"
    wanted = json.loads(json_text(asdict(spec), indent=None))
    if manifest.exists() and json.loads(manifest.read_text()) != wanted:
        raise field_error(
            ConfigError,
            "--out",
            "holds chunks of a different evaluation (other episodes, seed, "
            "chunk size or environment); use another folder",
            str(folder),
        )
    write_file(manifest, json_text(asdict(spec), indent=None))
    from hmhs.app.runs import write_provenance
    from hmhs.campaign.runner import chunk_seed
    from hmhs.provenance import collect, now, package_versions

    seeds = {"evaluation": spec.seed, "chunks": [chunk_seed(spec.seed, i) for i in range(spec.chunks)]}
    extra = {
        "status": "running",
        "execution": {"workers": workers},
        "environment": package_versions(("gymnasium", "highway-env", "pygame-ce")),
    }
    record = collect("shield evaluate", spec, seeds=seeds, extra=extra)
    write_provenance(folder, record)
    chunks = execute(
        run_chunk_to_file,
        _ChunkJob(spec, str(folder)),
        spec.chunks,
        workers=workers,
        progress=progress,
        label="shield chunks",
    )
    rows = [r for c in chunks for r in c["rows"]]
    for r in rows:  # chunk files store inf/NaN as null
        r["time_to_goal"] = np.nan if r["time_to_goal"] is None else r["time_to_goal"]
        r["min_margin"] = np.inf if r["min_margin"] is None else r["min_margin"]
    m = metrics(rows, spec.variants)
    m["spec"] = asdict(spec)
    m["wall_seconds"] = time.perf_counter() - start
    m["cpu_seconds"] = float(sum(c["cpu_seconds"] for c in chunks))
    m["load_average_start_end"] = [load0, os.getloadavg()]
    m["chunk_seeds"] = [c["seed"] for c in chunks]
    write_file(folder / "episodes.jsonl", "".join(
        json_text(r, indent=None)
        + "\n" for r in rows))
    from hmhs.app.campaign_report import write_json

    write_json(folder / "metrics.json", m)
    write_file(folder / "summary.md", summary_table(m))
    m["figures"] = [str(variants_figure(m, folder / "variants.png"))]
    if render:
        m["figures"] += [str(p) for p in render_episode(env_id, int(seed) + 7, "aggressive", folder)]
    record.update(
        status="complete", ended=now(),
        outputs=["metrics.json", "summary.md", "episodes.jsonl", "chunks/", "variants.png"]
        + [Path(p).name for p in m.get("figures", [])],
    )
    write_provenance(folder, record)
    return m
