"""The paper's intersection (Sec. IV-B, VIII, Fig. 3) as a :class:`hmhs.scene.Scene` with N = 1.

Every number comes from :class:`hmhs.examples.intersection.IntersectionParams` (the paper's
values and the documented defaults, validated there): vehicle 1 is the controlled vehicle (eq. (1)),
vehicle 2 the agent ``"vehicle2"`` with modes a, c, b (β_a, β_c, β_b), the mode chain
a -> c -> b (event σ), the estimator of Sec. VIII (q̂1 = {a,b,c}, q̂2 = {b,c}, q̂3 = {b}) and the
moving-average events y_cb (threshold 0) and y_b (threshold −d̄) over the window T. The scene's
family is ``"constant"`` (Prop. 15): its capture sets and supervisor decisions are those of
``hmhs.pre.order`` / ``hmhs.supervisor.order`` (tests/test_scene.py checks them on random states).
"""

from __future__ import annotations

from typing import Any

from hmhs.scene import Agent, ConflictZone, EstimatorSpec, Mode, MovingAverageDetection, Scene


def paper_intersection(params: Any = None, **overrides: float) -> Scene:
    """The intersection of Sec. VIII as a scene (N = 1).

    Parameters
    ----------
    params : IntersectionParams, optional
        Default: ``IntersectionParams()``.
    **overrides : float
        Field overrides (``IntersectionParams.with_overrides``: validated, unknown names refused).

    Examples
    --------
    >>> from hmhs.examples.paper_scene import paper_intersection
    >>> s = paper_intersection(dt=0.05)
    >>> s.dt, s.agents[0].name, s.plan_family
    (0.05, 'vehicle2', 'constant')
    """
    from hmhs.examples import intersection as ix

    p = ix.IntersectionParams() if params is None else ix.params_or_default(params)
    if overrides:
        p = p.with_overrides(**overrides)
    ego, car2 = ix.agents(p)
    q1, q2, q3 = ix.Q1, ix.Q2, ix.Q3
    agent = Agent(
        name="vehicle2",
        dynamics=car2,
        modes=tuple(Mode(q, p.beta[q]) for q in ix.MODES),
        d_bar=p.d_bar,
        zones=(ConflictZone(ego=(p.L1, p.U1), agent=(p.L2, p.U2)),),
        transitions={("a", ix.SIGMA): "c", ("c", ix.SIGMA): "b"},
        initial_modes=frozenset(ix.MODES),
        estimator=EstimatorSpec(
            modes=(q1, q2, q3),
            events=(ix.Y_CB, ix.Y_B),
            transitions={(q1, ix.Y_CB): q2, (q1, ix.Y_B): q3, (q2, ix.Y_B): q3},
            initial=q1,
            names=tuple(ix.ESTIMATE_NAMES[q] for q in (q1, q2, q3)),
        ),
        detection=MovingAverageDetection({ix.Y_CB: 0.0, ix.Y_B: -p.d_bar}),
    )
    return Scene(ego=ego, u_bounds=(p.u_low, p.u_high), agents=(agent,), dt=p.dt,
                 window=p.window, family="constant", name="paper-intersection")
