"""Settings of the grid Pre: one frozen value (``GridPreSettings``), validated on construction."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hmhs.errors import ConfigError, field_error
from hmhs.sets import Box, Grid

_SAFE_EXIT = 1  # block piece entirely beyond a safe exit face: the state is safe for ever
_UNSAFE_EXIT = 2  # block piece (partly) beyond a face not declared safe: captured
_ENCLOSURES = ("auto", "lipschitz", "monotone")




@dataclass(frozen=True)
class GridPreSettings:
    """Settings of the grid predecessor operator (one frozen value, hj_reachability style).

    Parameters
    ----------
    grid : Grid
        The regular grid of nodes; cells are ``node ± spacing/2``.
    dt : float
        Step of the discrete-time game (zero-order hold of the control), > 0.
    control_samples : int or sequence of int
        Samples per control axis, evenly spaced over ``U`` including its bounds (>= 1; 1 takes
        the midpoint). More samples: a larger controller choice (smaller capture set).
    substeps : int
        Tube boxes per step for the test "the trajectory hits S between samples" (>= 1).
    integration_steps : int
        RK4 steps per substep of the monotone enclosure (>= 1).
    enclosure : {"auto", "lipschitz", "monotone"}
        How the one-step reachable set of a cell is over-approximated (module docstring).
        ``"auto"`` (default): ``"lipschitz"`` when ``lipschitz`` or ``mixture_resolution > 1`` is
        given, else ``"monotone"`` when ``f`` passes the cooperativity probe (it needs no
        Lipschitz constant, so saturations written with ``np.where`` are fine), else
        ``"lipschitz"``; the operator's ``settings.enclosure`` says which.
    lipschitz : array (n, n), optional
        Nonnegative Lipschitz matrix of ``f`` in ``x`` (``enclosure="lipschitz"``); ``None``
        estimates it from differences between neighbouring nodes.
    mixture_resolution : int
        Lattice resolution ``k`` of the cover of ``conv(V)`` by boxes (lipschitz; 1 = the box
        hull of ``V``). ``k > 1`` requires ``f`` affine in ``d`` (checked).
    blocks : tuple of tuples of int, optional
        A partition of the state axes into decoupled blocks (``f`` restricted to a block depends
        only on that block's coordinates; checked by probing). ``None``: one block.
    safe_states : tuple of Box
        Boxes of states the user asserts are safe for ever (from there some control avoids every
        target of Alg. 1 for ever, e.g. "vehicle past the conflict zone" with positive speeds,
        or a rest state). A successor box inside one of them
        needs no further check; any other successor leaving the grid cover is captured. Closed
        boxes: give an open bound next to the target as ``np.nextafter(bound, ±inf)``.
    state_bounds : Box, optional
        A box the states never leave (e.g. speed saturation); enclosures are clipped to it.
    tolerance : float or "auto"
        Absolute outward inflation (state units) of every enclosure box, for rounding and
        integration error. 0 keeps exact index rounding (a box on cell faces meets one cell).
        ``"auto"`` (default): 0 for the closed-form lipschitz enclosure; for the monotone
        enclosure twice the step-doubling estimate of the RK4 error (largest change of the
        node enclosures when ``integration_steps`` is doubled), per axis.
    max_sweeps : int
        Bound on the number of sweeps of the fixed-point iteration.
    hold_horizon : float, "auto" or None
        Horizon (seconds) of the hold certificate (docs/grid.md, "hold certificate"); ``None``
        switches it off. Any horizon is sound: the certificate only adds cells that are truly
        safe, and a longer one certifies more at more cost. ``"auto"`` (default): chosen from
        the model and the grid when the operator is built, with the monotone enclosure only
        (with the Lipschitz one it resolves to ``None``, as the certificate needs Kamke's
        comparison); the operator's ``hold_choice`` says what was chosen and why (derivation:
        docs/grid.md, "the default horizon").
    hold_substeps : int or "auto"
        Tube boxes of the hold certificate over ``hold_horizon``. ``"auto"`` (default): as many
        as keep every tube box within about two cells (the horizon divided by twice the
        shortest time any coordinate needs to cross one cell at the largest rate ``|f_i|`` on
        the grid nodes), between 8 and 128.
    shift_invariance : bool
        Integrate the enclosures once per class of nodes that differ only along axes ``f`` does
        not depend on (probed; axes with finite ``state_bounds`` excluded), and shift the
        boxes (default ``True``). The flow commutes with such shifts, so the result is the
        same set (tested); ``False`` integrates from every node.
    """

    grid: Grid
    dt: float
    control_samples: int | tuple[int, ...] = 3
    substeps: int = 4
    integration_steps: int = 4
    enclosure: str = "auto"
    lipschitz: np.ndarray | None = field(default=None, compare=False)
    mixture_resolution: int = 1
    blocks: tuple[tuple[int, ...], ...] | None = None
    safe_states: tuple[Box, ...] = field(default=(), compare=False)
    state_bounds: Box | None = field(default=None, compare=False)
    tolerance: float | str = "auto"
    max_sweeps: int = 100_000
    hold_horizon: float | str | None = "auto"
    hold_substeps: int | str = "auto"
    shift_invariance: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.grid, Grid):
            raise field_error(ConfigError, "grid", "must be an hmhs.sets.Grid", type(self.grid).__name__)
        n = self.grid.dim
        if not (isinstance(self.dt, int | float) and math.isfinite(self.dt) and self.dt > 0):
            raise field_error(ConfigError, "dt", "must be a finite float > 0", self.dt)
        cs = self.control_samples
        cs_t = (cs,) if isinstance(cs, int) else tuple(cs)
        if not cs_t or any(isinstance(c, bool) or not isinstance(c, int) or c < 1 for c in cs_t):
            raise field_error(ConfigError, "control_samples", "must be integers >= 1", cs)
        object.__setattr__(self, "control_samples", cs_t if len(cs_t) > 1 else cs_t[0])
        for name in ("substeps", "integration_steps", "mixture_resolution", "max_sweeps", "hold_substeps"):
            v = getattr(self, name)
            if name == "hold_substeps" and v == "auto":
                continue
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                extra = " or 'auto'" if name == "hold_substeps" else ""
                raise field_error(ConfigError, name, "must be an integer >= 1" + extra, v)
        if self.enclosure not in _ENCLOSURES:
            raise field_error(ConfigError, "enclosure", f"must be one of {list(_ENCLOSURES)}", self.enclosure)
        if self.lipschitz is not None:
            lip = np.asarray(self.lipschitz, dtype=float)
            if lip.shape != (n, n) or not np.all(np.isfinite(lip)) or np.any(lip < 0):
                raise field_error(
                    ConfigError, "lipschitz", f"must be a finite nonnegative ({n}, {n}) matrix", lip.shape
                )
            lip = lip.copy()
            lip.flags.writeable = False
            object.__setattr__(self, "lipschitz", lip)
        if self.blocks is not None:
            blocks = tuple(tuple(int(a) for a in b) for b in self.blocks)
            flat = sorted(a for b in blocks for a in b)
            if flat != list(range(n)) or any(not b for b in blocks):
                raise field_error(ConfigError, "blocks", f"must partition the axes 0..{n - 1}", self.blocks)
            object.__setattr__(self, "blocks", blocks)
        safe = tuple(self.safe_states)
        for i, b in enumerate(safe):
            if not isinstance(b, Box) or b.dim != n or b.is_empty():
                raise field_error(
                    ConfigError, f"safe_states[{i}]", f"must be a non-empty Box of dimension {n}", b
                )
        object.__setattr__(self, "safe_states", safe)
        if self.state_bounds is not None:
            if not isinstance(self.state_bounds, Box) or self.state_bounds.dim != n:
                raise field_error(
                    ConfigError, "state_bounds", f"must be a Box of dimension {n}", self.state_bounds
                )
            if self.state_bounds.is_empty():
                raise field_error(ConfigError, "state_bounds", "must be non-empty")
        if not isinstance(self.shift_invariance, bool):
            raise field_error(ConfigError, "shift_invariance", "must be a bool", self.shift_invariance)
        if self.hold_horizon is not None and self.hold_horizon != "auto" and not (
            isinstance(self.hold_horizon, int | float)
            and not isinstance(self.hold_horizon, bool)
            and math.isfinite(self.hold_horizon)
            and self.hold_horizon > 0
        ):
            raise field_error(
                ConfigError, "hold_horizon", "must be a finite float > 0, 'auto' or None", self.hold_horizon
            )
        if self.hold_horizon not in (None, "auto") and self.enclosure == "lipschitz":
            raise field_error(
                ConfigError, "hold_horizon", "the hold certificate needs enclosure='monotone'", self.enclosure
            )
        if self.tolerance != "auto" and not (
            isinstance(self.tolerance, int | float) and math.isfinite(self.tolerance) and self.tolerance >= 0
        ):
            raise field_error(
                ConfigError, "tolerance", "must be a finite float >= 0 or 'auto'", self.tolerance
            )

    def control_grid(self, control_set: Box) -> np.ndarray:
        """The control samples, shape ``(nu, m)``: a tensor grid over ``U`` with its vertices."""
        m = control_set.dim
        cs = self.control_samples
        counts = (cs,) * m if isinstance(cs, int) else cs
        if len(counts) != m:
            raise field_error(
                ConfigError, "control_samples", f"must give one count per control axis ({m})", cs
            )
        axes = []
        for a in range(m):
            lo, hi = float(control_set.lower[a]), float(control_set.upper[a])
            axes.append(np.array([(lo + hi) / 2]) if counts[a] == 1 else np.linspace(lo, hi, counts[a]))
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, m)
