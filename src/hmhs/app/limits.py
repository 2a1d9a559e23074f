"""The product's resource caps, checked before any work (one line naming the flag or field).

An absurd size must fail in the first second, not after minutes of allocation or with a
``MemoryError`` traceback. The caps (far above every shipped scenario and documented run):

- :data:`MAX_STEPS` sampling steps per run, campaign episode or falsification candidate
  (``duration / dt``, ``horizon / dt``; the scenario files' own cap, ``hmhs.config.MAX_STEPS``);
- :data:`MAX_RUN_BYTES` estimated memory of the trajectories of one ``hmhs run`` (every step of
  every state, input and estimate is kept for the figures: about 64 bytes per step and state
  coordinate, measured 250 bytes per step for the 4-state intersection);
- :data:`MAX_EPISODES` episodes, :data:`MAX_CHUNKS` chunks, :data:`MAX_CHUNK_SIZE` episodes per
  chunk (the memory of one chunk grows with it; chunks are what a worker holds);
- :data:`MAX_DELAY_STEPS` steps of a measurement or actuation delay (a delay queue holds one
  array per step);
- :data:`MAX_CHUNK_BYTES` estimated memory of the delay queues of one chunk (chunk size x delay
  steps x states x 16 bytes);
- :data:`MAX_EVALUATIONS` corner, Sobol and differential-evolution evaluations of a search.

Durations, horizons and delays must also be whole multiples of ``dt`` (``0.15`` with ``dt =
0.1`` would run one step and report 0.15 s).

Examples
--------
>>> check_steps("--duration", 40.0, 0.1)
400
>>> check_steps("--duration", 1e12, 0.1)
Traceback (most recent call last):
...
hmhs.errors.ConfigError: --duration: must span at most 10000000 steps of dt = 0.1 s (got 1000000000000.0)
"""

from __future__ import annotations

import math
from typing import Any

from hmhs.config import MAX_STEPS
from hmhs.errors import ConfigError, field_error
from hmhs.tolerances import steps_of

MAX_RUN_BYTES: int = 4 << 30
MAX_EPISODES: int = 10_000_000
MAX_CHUNKS: int = 100_000
MAX_CHUNK_SIZE: int = 100_000
MAX_DELAY_STEPS: int = 10_000
MAX_EVALUATIONS: int = 10_000_000
#: Memory cap of the delay queues of one chunk (bytes), and the bytes queued per delay step,
#: episode and state coordinate (a reading box: lower and upper bound, float64).
MAX_CHUNK_BYTES: int = 2 << 30
DELAY_BYTES_PER_STATE: int = 16
#: Estimated bytes a kept trajectory needs per step and state coordinate (see the docstring).
RUN_BYTES_PER_STEP_AND_STATE: int = 64


def check_steps(option: str, duration: Any, dt: float) -> int:
    """``duration / dt`` as a whole number of steps in ``[1, MAX_STEPS]``; else one line."""
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not math.isfinite(duration):
        raise field_error(ConfigError, option, "must be a finite number of seconds", duration)
    if duration < dt:
        raise field_error(ConfigError, option, f"must be >= dt = {dt!r} s", duration)
    if duration / dt > MAX_STEPS:
        raise field_error(ConfigError, option, f"must span at most {MAX_STEPS} steps of dt = {dt!r} s",
                          duration)
    n = steps_of(float(duration), float(dt))
    if n is None:
        raise field_error(ConfigError, option, f"must be a whole multiple of dt = {dt!r} s", duration)
    return n


def check_count(option: str, value: Any, cap: int, low: int = 1) -> int:
    """An integer in ``[low, cap]``; else one line naming ``option`` and the cap."""
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise field_error(ConfigError, option, f"must be an integer >= {low}", value)
    if value > cap:
        raise field_error(ConfigError, option, f"must be at most {cap} (the product's cap)", value)
    return value


def check_run_memory(option: str, steps: int, states: int, runs: int) -> None:
    """Refuse a run whose kept trajectories would need more than :data:`MAX_RUN_BYTES`."""
    need = runs * (steps + 1) * states * RUN_BYTES_PER_STEP_AND_STATE
    if need > MAX_RUN_BYTES:
        raise field_error(ConfigError, option, f"{runs} runs of {steps} steps would need about "
                          f"{need / 2**30:.1f} GiB, over the cap of {MAX_RUN_BYTES / 2**30:.0f} GiB",
                          None)


def check_delays(setting: Any, dt: float, prefix: str = "--") -> None:
    """Delays of an ``ErrorSetting`` (or None): whole multiples of ``dt``, at most
    :data:`MAX_DELAY_STEPS` steps each; the option names follow ``prefix`` (``--`` or a file
    table such as ``measurement.``)."""
    if setting is None:
        return
    model = setting.model
    for name in ("measurement_delay", "actuation_delay"):
        value = float(getattr(model, name))
        option = f"{prefix}{name.replace('_', '-')}" if prefix == "--" else f"{prefix}{name}"
        if value == 0:
            continue
        if value / dt > MAX_DELAY_STEPS:
            raise field_error(ConfigError, option, f"must be at most {MAX_DELAY_STEPS} steps of dt = "
                              f"{dt!r} s", value)
        if steps_of(value, dt) is None:
            raise field_error(ConfigError, option, f"must be a multiple of dt = {dt!r} (seconds)", value)


def check_campaign(spec: Any, given: dict[str, Any] | None = None) -> None:
    """Caps of a ``CampaignSpec``: episodes (>= 2: the paired intervals need two), chunks, chunk
    size, steps per episode, delays. ``given``: the options set on the command line (named
    ``--episodes`` ...); the others are named as fields of the file's ``[campaign]`` table."""
    given = given or {}

    def name(field: str) -> str:
        return f"--{field.replace('_', '-')}" if given.get(field) is not None else f"campaign.{field}"

    check_count(name("episodes"), int(spec.episodes), MAX_EPISODES, low=2)
    check_count(name("chunk_size"), int(spec.chunk_size), MAX_CHUNK_SIZE)
    if spec.chunks > MAX_CHUNKS:
        raise field_error(ConfigError, name("chunk_size"), f"{spec.episodes} episodes in chunks of "
                          f"{spec.chunk_size} make {spec.chunks} chunks, over the cap of {MAX_CHUNKS}",
                          spec.chunk_size)
    dt = float(spec.params.dt)
    check_steps(name("duration"), float(spec.duration), dt)
    check_delays(spec.measurement, dt, "--" if given.get("measurement") is not None else "measurement.")
    if spec.measurement is not None:  # delay queues: one array of the chunk's states per step
        from hmhs.campaign.core import CampaignScene

        params = spec.params
        states = 2 * params.scene.n_agents + 2 if isinstance(params, CampaignScene) else 4
        m = spec.measurement.model
        queued = 1 + round(float(m.measurement_delay) / dt) + round(float(m.actuation_delay) / dt)
        need = int(spec.chunk_size) * queued * states * DELAY_BYTES_PER_STATE
        if need > MAX_CHUNK_BYTES:
            raise field_error(ConfigError, name("chunk_size"), f"chunks of {spec.chunk_size} episodes "
                              f"with {queued - 1} delay steps would queue about {need / 2**30:.1f} GiB, "
                              f"over the cap of {MAX_CHUNK_BYTES / 2**30:.0f} GiB per chunk",
                              spec.chunk_size)


def check_search(spec: Any) -> None:
    """Caps of a ``FalsificationSpec``: horizon steps, evaluations of each stage, delays."""
    dt = float(spec.params.dt)
    check_steps("--horizon", float(spec.horizon), dt)
    check_count("--corners", int(spec.corners), MAX_EVALUATIONS, low=0)
    check_count("--sobol", int(spec.sobol), MAX_EVALUATIONS, low=0)
    check_count("--de-popsize", int(spec.de_popsize), MAX_EVALUATIONS, low=0)
    check_count("--de-maxiter", int(spec.de_maxiter), MAX_EVALUATIONS, low=0)
    if int(spec.de_popsize) * int(spec.de_maxiter) > MAX_EVALUATIONS:
        raise field_error(ConfigError, "--de-maxiter", f"popsize x maxiter must be at most "
                          f"{MAX_EVALUATIONS}", spec.de_maxiter)
    check_delays(spec.measurement, dt)


__all__ = [
    "MAX_CHUNKS",
    "MAX_CHUNK_BYTES",
    "MAX_CHUNK_SIZE",
    "MAX_DELAY_STEPS",
    "MAX_EPISODES",
    "MAX_EVALUATIONS",
    "MAX_RUN_BYTES",
    "MAX_STEPS",
    "check_campaign",
    "check_count",
    "check_delays",
    "check_run_memory",
    "check_search",
    "check_steps",
]
