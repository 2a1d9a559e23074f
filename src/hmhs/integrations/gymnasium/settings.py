"""The frozen settings of the highway-env shield (:class:`ShieldSettings`), checked on construction."""

from __future__ import annotations

from dataclasses import dataclass, field

from hmhs.errors import ConfigError, field_error
from hmhs.integrations.gymnasium.geometry import ZoneMargins


@dataclass(frozen=True)
class ShieldSettings:
    """Model allowances of the shield (all measured with :func:`.calibration.record`; see docs).

    Parameters
    ----------
    margins : ZoneMargins
        Footprint allowances of the conflict zones.
    rho_ego, rho_agent : (float, float)
        Band of path progress per unit speed (curvature x lateral offset, heading error).
    eps_ego, eps_agent : float
        Progress deficit at low speed [m/s] (sideways motion while the steering saturates).
    reverse : float
        How far an agent may roll back behind its furthest point [m] (stopped IDM vehicles
        reverse when the leader is close): a zone counts as passed only beyond it.
    horizon : int
        Plan horizon in policy periods.
    go_periods : int
        ``M``: the plans go for ``m = 0 .. M`` periods before braking, or for ever (:mod:`.plans`;
        ``M = 0``: brake at once or go for ever, the first version's family); capped so that the
        brake rule has reached its lowest target before the horizon.
    grid : int
        Candidate accelerations for continuous actions (plus the desired one).
    v_go : float
        Speed of the continuous "go" rule [m/s].
    tol_speed : float
        Tolerance of the speed checks of the monitor [m/s].
    spawn_sigmas : float or None
        Truncation (in standard deviations) of the environment's normal spawn draws of position
        and speed (:func:`.calibration.spawn_model`); ``None``: vehicles added later are not
        modelled (the first version's behaviour).
    intent : {"estimated", "worst-case", "oracle"}
        Where the other drivers' routes come from. ``"estimated"`` (default): observation only
        (position, speed, heading, size, whether crashed, and the map); the route is a hidden
        mode, estimated from the lane geometry (:class:`.intent.RouteEstimator`), and the zones
        are the union over the routes still possible. ``"worst-case"``: observation only, no
        estimation: the union over every route allowed by the first observation.
        ``"oracle"``: each vehicle's ``route`` is read from the simulator (privileged; the
        reference to compare against).
    intent_margin : float
        Extra footprint allowance before the estimator excludes a route [m].
    band_scale : float
        Factor on every driver's acceleration band ``[a_lo, a_hi]`` (observed vehicles and the
        vehicles that may appear). ``1`` (default): the bands of the environment's driver model.
        **Below 1 an ablation, not sound**: it measures what the band costs (docs/gymnasium.md);
        ``0`` predicts every driver at constant speed. The windows' low-speed deficit
        ``eps_agent`` is scaled with it, so that its exit shift ``eps vmax / |a_lo|`` stays that
        of the model. The monitor flags every driver outside the narrowed band.
    one_step : bool
        ``True``: **an ablation, not sound**: an action is admissible when its first period
        alone avoids every zone during its window (no plan after it, no recursive feasibility);
        measures what the plans cost. ``False`` (default): the plan family above.
    """

    margins: ZoneMargins = field(default_factory=ZoneMargins)
    rho_ego: tuple[float, float] = (0.95, 1.08)
    rho_agent: tuple[float, float] = (0.95, 1.12)
    eps_ego: float = 0.2
    eps_agent: float = 0.5
    reverse: float = 1.5
    horizon: int = 15
    go_periods: int = 8
    grid: int = 41
    v_go: float = 10.0
    tol_speed: float = 1e-6
    spawn_sigmas: float | None = 5.0
    intent: str = "estimated"
    intent_margin: float = 1.0
    band_scale: float = 1.0
    one_step: bool = False

    INTENTS = ("estimated", "worst-case", "oracle")

    def __post_init__(self) -> None:
        if self.intent not in self.INTENTS:
            raise field_error(ConfigError, "intent", f"must be one of {', '.join(self.INTENTS)}", self.intent)
        for name in ("rho_ego", "rho_agent"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= 1 <= hi:
                raise field_error(ConfigError, name, "must satisfy 0 < lo <= 1 <= hi", (lo, hi))
        if self.spawn_sigmas is not None and not self.spawn_sigmas > 0:
            raise field_error(ConfigError, "spawn_sigmas", "must be > 0 or None", self.spawn_sigmas)
        for name in ("eps_ego", "eps_agent", "reverse", "tol_speed", "intent_margin"):
            if not getattr(self, name) >= 0:
                raise field_error(ConfigError, name, "must be >= 0", getattr(self, name))
        if not 0 <= self.band_scale <= 1:
            raise field_error(ConfigError, "band_scale", "must satisfy 0 <= band_scale <= 1", self.band_scale)
        if self.horizon < 1:
            raise field_error(ConfigError, "horizon", "must be >= 1", self.horizon)
        if self.go_periods < 0:
            raise field_error(ConfigError, "go_periods", "must be >= 0", self.go_periods)
        if self.grid < 2:
            raise field_error(ConfigError, "grid", "must be >= 2", self.grid)
