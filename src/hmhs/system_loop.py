"""A generic closed loop for any :class:`~hmhs.model.HiddenModeSystem` and any supervisor.

``simulate_system`` runs one sampled closed loop (period ``dt``, zero-order hold of the input as
in the supervisors' guarantees): at each sampling instant the estimate is updated, the driver
proposes ``u_d``, the supervisor (anything with ``decide(estimate, x, u_desired)`` returning an
object with ``u`` and ``overridden``: :class:`~hmhs.supervisor.grid.GridSupervisor`,
:class:`~hmhs.supervisor.order.OrderSupervisor`, or ``None`` for no supervision) picks the input,
and the true hybrid system is integrated over the period with RK4 substeps, the hidden mode and
the disturbance following the given signals. The result records everything and plots 2-D
slices of capture sets with the trajectory (:meth:`LoopResult.plot`).

The two-vehicle campaign loop (``hmhs.simulate``) is batch-first and specialised; this one is
for one trajectory of a user's own model (tutorial: docs/tutorial-own-model.md).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hmhs.errors import ConfigError, StateError, field_error
from hmhs.estimator import Estimate, Estimator
from hmhs.model import HiddenModeSystem
from hmhs.sets import Box, GridSet, Set

__all__ = ["LoopResult", "simulate_system"]

Driver = Callable[[int, float, np.ndarray], Any]
ModeSignal = Callable[[int, float, np.ndarray], str]
DisturbanceSignal = Callable[[int, float, np.ndarray, str, np.random.Generator], Any]
EstimateUpdate = Callable[[int, float, np.ndarray, Estimate, str], Estimate]


@dataclass(frozen=True)
class LoopResult:
    """One closed-loop trajectory.

    Attributes
    ----------
    system : HiddenModeSystem
    times : array (T + 1,)
        Sampling instants (s).
    states : array (T + 1, n)
        States at the sampling instants.
    path : array (T * substeps + 1, n)
        States at every integration substep (to test the inter-sample behaviour).
    desired, inputs : array (T, m)
        The driver's proposal and the applied input at each instant.
    overridden : bool array (T,)
    certified : bool array (T,)
        The supervisor's ``certified`` flag where it has one (else True).
    modes : tuple of str, length T
        The true (hidden) mode over each period.
    estimates : tuple of Estimate, length T
    capture : mapping estimate -> Set
        Capture sets to draw (optional).
    seed : int or None
        The seed of the disturbance generator.
    """

    system: HiddenModeSystem
    times: np.ndarray
    states: np.ndarray
    path: np.ndarray
    desired: np.ndarray
    inputs: np.ndarray
    overridden: np.ndarray
    certified: np.ndarray
    modes: tuple[str, ...]
    estimates: tuple[Estimate, ...]
    capture: Mapping[Estimate, Set] = field(default_factory=dict)
    seed: int | None = None

    @property
    def entered_unsafe(self) -> bool:
        """Whether any integration substep lies in the system's ``Bad``."""
        return bool(np.any(self.system.unsafe.contains(self.path)))

    @property
    def override_rate(self) -> float:
        return float(np.mean(self.overridden)) if self.overridden.size else 0.0

    def plot(
        self,
        axes: tuple[int, int] = (0, 1),
        estimates: Iterable[Iterable[str]] | None = None,
        at: Sequence[float] | None = None,
        ax: Any = None,
        resolution: int = 200,
    ) -> Any:
        """A 2-D slice of the capture sets with the trajectory; returns the matplotlib Figure.

        Parameters
        ----------
        axes : (i, j)
            State coordinates on the horizontal and vertical axis.
        estimates : iterable of estimates, optional
            Which capture sets to draw (default: every one in ``capture``).
        at : sequence of float, optional
            Values of the other coordinates for the slice (default: the initial state). GridSets
            are drawn at their nearest nodes.
        ax : matplotlib Axes, optional
        resolution : int
            Samples per axis for sets that are not GridSets.
        """
        import matplotlib.pyplot as plt
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        i, j = axes
        n = self.system.state_dim
        if not (0 <= i < n and 0 <= j < n and i != j):
            raise field_error(ConfigError, "axes", f"must be two different indices in 0..{n - 1}", axes)
        ref = np.asarray(self.states[0] if at is None else at, dtype=float)
        if ref.shape != (n,):
            raise field_error(ConfigError, "at", f"must give all {n} coordinates", ref.shape)
        if ax is None:
            fig, ax = plt.subplots(figsize=(9.5, 4.6))
        else:
            fig = ax.figure
        names = self.system.state_names
        chosen = list(self.capture) if estimates is None else [frozenset(e) for e in estimates]
        lo, hi = self._extent(i, j, chosen)
        xs = np.linspace(lo[0], hi[0], resolution)
        ys = np.linspace(lo[1], hi[1], resolution)
        mesh = np.broadcast_to(ref, (resolution, resolution, n)).copy()
        mesh[..., i], mesh[..., j] = np.meshgrid(xs, ys)
        colours = plt.cm.tab10.colors
        order = sorted(chosen, key=lambda e: (-len(e), sorted(e)))
        colour_of = {e: colours[k % len(colours)] for k, e in enumerate(order)}
        handles = []
        bad = self.system.unsafe.contains(mesh)
        if bad.any():
            ax.contourf(xs, ys, bad.astype(float), levels=[0.5, 1.5], colors=["black"], alpha=0.35)
            handles.append(Patch(color="black", alpha=0.35, label="unsafe set Bad"))
        for est in order:
            s = self.capture[est]
            inside = _slice(s, mesh, i, j, ref)
            c = colour_of[est]
            if inside.any():
                ax.contourf(xs, ys, inside.astype(float), levels=[0.5, 1.5], colors=[c], alpha=0.25)
                ax.contour(xs, ys, inside.astype(float), levels=[0.5], colors=[c], linewidths=1.2)
            label = "capture set for estimate {" + ",".join(sorted(est)) + "}"
            handles.append(Patch(color=c, alpha=0.4, label=label))
        ax.plot(self.path[:, i], self.path[:, j], color="tab:gray", lw=1.0)
        pts = self.states[:-1]
        ov = self.overridden
        # each sample in the colour of the capture set of the estimate in force there: the path
        # may cross a set drawn for another estimate, never the set of its own
        est = list(self.estimates)[: len(pts)]
        cols = [colour_of.get(e, "0.45") for e in est]
        ax.scatter(pts[~ov, i], pts[~ov, j], s=10, c=[c for c, o in zip(cols, ov, strict=True) if not o],
                   zorder=3)
        ax.scatter(pts[ov, i], pts[ov, j], s=18, c=[c for c, o in zip(cols, ov, strict=True) if o],
                   marker="x", zorder=3)
        for k in range(1, len(est)):
            if est[k] != est[k - 1]:
                ax.scatter([pts[k, i]], [pts[k, j]], s=60, marker="D", facecolors="none",
                           edgecolors="k", zorder=4)
                ax.annotate("q̂ → {" + ",".join(sorted(est[k])) + f"}} at t = {self.times[k]:.1f} s",
                            (pts[k, i], pts[k, j]), textcoords="offset points", xytext=(6, 6),
                            fontsize=7)
        x0 = self.states[0]
        ax.scatter([x0[i]], [x0[j]], s=50, facecolors="none", edgecolors="k", zorder=4)
        handles += [
            Line2D([], [], color="tab:gray", label="trajectory (dots: the estimate's set colour)"),
            Line2D([], [], color="0.3", marker="o", ls="", ms=4, label="driver's input passed"),
            Line2D([], [], color="0.3", marker="x", ls="", ms=5, label="supervisor overrode"),
            Line2D([], [], color="k", marker="D", mfc="none", ls="", ms=6, label="estimate changes"),
            Line2D([], [], color="k", marker="o", mfc="none", ls="", ms=7, label="start"),
        ]
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_xlabel(names[i])
        ax.set_ylabel(names[j])
        others = [f"{names[a]} = {ref[a]:g}" for a in range(n) if a not in (i, j)]
        ax.set_title("closed loop" + (f" (slice at {', '.join(others)})" if others else ""))
        # outside the axes: the sets fill the plot and a legend inside would hide them
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
        fig.tight_layout()
        return fig

    def _extent(self, i: int, j: int, chosen: list[Estimate]) -> tuple[np.ndarray, np.ndarray]:
        grids = [self.capture[e].grid for e in chosen if isinstance(self.capture[e], GridSet)]
        if grids:
            g = grids[0]
            return np.array([g.lower[i], g.lower[j]]), np.array([g.upper[i], g.upper[j]])
        pts = self.path[:, [i, j]]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = np.maximum(0.25 * (hi - lo), 1.0)
        return lo - pad, hi + pad


def _slice(s: Set, mesh: np.ndarray, i: int, j: int, ref: np.ndarray) -> np.ndarray:
    """Membership on the slice; GridSets at their nearest node (a mask, not an interpolation)."""
    if isinstance(s, GridSet):
        g = s.grid
        idx = []
        for a in range(g.dim):
            vals = mesh[..., a]
            k = np.rint((vals - g.lower[a]) / g.spacing[a]).astype(int) if g.shape[a] > 1 else 0 * vals
            idx.append(np.clip(k, 0, g.shape[a] - 1).astype(int))
        return np.asarray(s.mask)[tuple(idx)]
    return np.asarray(s.contains(mesh), dtype=bool)


def _vertex_disturbance(system: HiddenModeSystem) -> DisturbanceSignal:
    def signal(k: int, t: float, x: np.ndarray, mode: str, rng: np.random.Generator) -> np.ndarray:
        box = system.disturbance_for(mode)
        return np.where(rng.random(box.dim) < 0.5, box.lower, box.upper).astype(float)

    return signal


def simulate_system(
    system: HiddenModeSystem,
    x0: Any,
    steps: int,
    dt: float,
    driver: Driver,
    supervisor: Any = None,
    estimator: Estimator | None = None,
    estimate_update: EstimateUpdate | None = None,
    mode: ModeSignal | str | None = None,
    disturbance: DisturbanceSignal | None = None,
    substeps: int = 10,
    state_bounds: Box | None = None,
    capture: Mapping[Any, Set] | None = None,
    seed: int | None = 0,
) -> LoopResult:
    """Run one sampled closed loop of ``system`` (module docstring).

    Parameters
    ----------
    system : HiddenModeSystem
    x0 : array (n,)
    steps : int
        Number of sampling periods.
    dt : float
        Sampling period (s); the input is held over it.
    driver : callable ``(k, t, x) -> u_d``
    supervisor : object with ``decide(estimate, x, u_desired)``, optional
        ``None``: the driver's input is applied as it is.
    estimator : Estimator, optional
        Its ``initial`` estimate starts the loop (default: all modes).
    estimate_update : callable ``(k, t, x, estimate, true_mode) -> estimate``, optional
        The detection (default: the estimate never changes).
    mode : str or callable ``(k, t, x) -> mode``, optional
        The hidden mode over each period (default: the first initial mode, constant).
    disturbance : callable ``(k, t, x, mode, rng) -> d``, optional
        Held over each substep (default: a random vertex of ``D`` per substep: bang-bang).
    substeps : int
        RK4 substeps per period.
    state_bounds : Box, optional
        States are clipped to it after each substep (saturation written as a projection).
    capture : mapping estimate -> Set, optional
        Capture sets stored for :meth:`LoopResult.plot`.
    seed : int, optional
        Seed of the disturbance generator (recorded in the result).

    Returns
    -------
    LoopResult
    """
    n, m = system.state_dim, system.control_dim
    x = np.asarray(x0, dtype=float)
    if x.shape != (n,) or not np.all(np.isfinite(x)):
        raise field_error(StateError, "x0", f"must be one finite state of shape ({n},)", x.shape)
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise field_error(ConfigError, "steps", "must be an integer >= 1", steps)
    if not (isinstance(dt, int | float) and np.isfinite(dt) and dt > 0):
        raise field_error(ConfigError, "dt", "must be a finite float > 0", dt)
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise field_error(ConfigError, "substeps", "must be an integer >= 1", substeps)
    if supervisor is not None and not callable(getattr(supervisor, "decide", None)):
        raise field_error(ConfigError, "supervisor", "must have decide(estimate, x, u_desired)", supervisor)
    rng = np.random.default_rng(seed)
    if mode is None:
        mode = sorted(system.initial_modes)[0]
    mode_fn = (lambda k, t, x, q=mode: q) if isinstance(mode, str) else mode
    dist_fn = disturbance or _vertex_disturbance(system)
    est: Estimate = estimator.initial if estimator is not None else frozenset(system.modes)
    if hasattr(supervisor, "reset"):
        supervisor.reset()
    h = dt / substeps
    states, path, desired, inputs = [x.copy()], [x.copy()], [], []
    overridden, certified, modes, estimates = [], [], [], []
    for k in range(steps):
        t = k * dt
        q = mode_fn(k, t, x)
        if q not in system.modes:
            raise field_error(StateError, "mode", f"must be one of {list(system.modes)}", q)
        if estimate_update is not None and k > 0:
            est = frozenset(estimate_update(k, t, x, est, q))
        ud = np.atleast_1d(np.asarray(driver(k, t, x.copy()), dtype=float))
        if ud.shape != (m,):
            raise field_error(StateError, "driver", f"must return {m} numbers", ud.shape)
        if supervisor is None:
            u, ov, cert = ud, False, True
        else:
            dec = supervisor.decide(est, x.copy(), ud if m > 1 else float(ud[0]))
            u = np.atleast_1d(np.asarray(dec.u, dtype=float))
            ov, cert = bool(dec.overridden), bool(getattr(dec, "certified", True))
        f = system.dynamics[q]
        for _ in range(substeps):
            d = np.atleast_1d(np.asarray(dist_fn(k, t, x, q, rng), dtype=float))
            k1 = f(x, u, d)
            k2 = f(x + 0.5 * h * k1, u, d)
            k3 = f(x + 0.5 * h * k2, u, d)
            k4 = f(x + h * k3, u, d)
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            if state_bounds is not None:
                x = np.clip(x, state_bounds.lower, state_bounds.upper)
            path.append(x.copy())
        states.append(x.copy())
        desired.append(ud)
        inputs.append(u)
        overridden.append(ov)
        certified.append(cert)
        modes.append(q)
        estimates.append(est)
    return LoopResult(
        system=system,
        times=np.arange(steps + 1) * dt,
        states=np.stack(states),
        path=np.stack(path),
        desired=np.stack(desired),
        inputs=np.stack(inputs),
        overridden=np.asarray(overridden, dtype=bool),
        certified=np.asarray(certified, dtype=bool),
        modes=tuple(modes),
        estimates=tuple(estimates),
        capture={frozenset(k): v for k, v in (capture or {}).items()},
        seed=seed,
    )
