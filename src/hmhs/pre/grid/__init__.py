"""Sound grid predecessor operator for any low-dimensional HMHS (Def. 17, Alg. 1, Lemma 1).

``Pre(q̂, S)`` for a system whose estimate ``q̂`` gives the differential inclusion
``ẋ ∈ f̂(x, q̂, u, D) = ∪_{q ∈ q̂} f(x, q, u, D)`` (Def. 10 (iii): inside ``q̂`` the mode switches
arbitrarily), computed on a regular :class:`~hmhs.sets.Grid` as a :class:`~hmhs.sets.GridSet`.

Method (a discrete-time min-max game on grid cells, solved to its fixed point)
-----------------------------------------------------------------------------
Cell ``c`` of node ``x_c`` is the closed box ``x_c ± h/2`` (``h`` = grid spacing); the cells
tile the *cover* ``[lower − h/2, upper + h/2]``. A cell is *safe* when the controller has, for
every point of the cell, a control sample ``u`` held for one step ``dt`` such that, against
every disturbance signal and every mode signal inside ``q̂``,

1. the trajectory over ``[0, dt]`` avoids ``S`` (the *tube* test), and
2. the state at ``dt`` lies in the union of safe cells (the *successor* test),

or ends in a region the user declared safe (``safe_states``). The captured cells
are the least fixed point of the complementary operator, started from the cells that touch
``S`` (outward rounding) and computed by in-place (Gauss-Seidel) sweeps until nothing changes.

Soundness: the true capture set is inside the computed one
-----------------------------------------------------------
By induction on the sweeps, every point of a safe cell is truly safe: the sampled
zero-order-hold feedback that picks the certified ``u`` keeps the continuous-time state out of
``S`` for ever, for every measurable disturbance and mode signal. Hence the true
``Pre(q̂, S)`` (any feedback, continuous time) is contained in the union of captured cells, and
in particular every grid node of the true set is marked. What makes this hold:

- Restricting the controller (finite control samples, zero-order hold over ``dt``) can only
  enlarge the computed capture set.
- The adversary is *not* restricted: tubes and successors are over-approximated for ALL
  measurable disturbance/mode signals, by one of two enclosures (``enclosure``):

  ``"lipschitz"`` (generic). With ``V`` the vector-field values at the node for every mode in
  ``q̂`` and every vertex of ``D`` (exact extremes when ``f`` is affine in ``d``; checked), a
  Lipschitz matrix ``L`` (``|f_i(y) − f_i(x)| <= Σ_j L_ij |y_j − x_j|``) and the a-priori tube
  radius ``R = (I − dt L)^{-1} (r0 + dt max|V|)``, every velocity along the step lies in
  ``conv(V) ⊕ [−LR, LR]``; so ``x(t) ∈ x_c ± r0 + t (conv(V) ⊕ [−LR, LR])``
  (the mean of the velocity lies in that closed convex set). ``conv(V)`` is covered by
  ``mixture_resolution``-lattice boxes (the adversary may choose any of them: a union, not a
  hull), which keeps diagonal velocity sets (Example 3) tight.

  ``"monotone"`` (order-preserving systems, Prop. 15/17). If every ``f(·, q, u, d)`` is
  cooperative (``∂f_i/∂x_j >= 0``, ``i ≠ j``; checked by probing) and monotone in ``d``, the
  Kamke comparison theorem bounds every solution of the inclusion from a cell by the solutions
  of ``ẋ = min_w f(x, w)`` from the lower corner and ``ẋ = max_w f(x, w)`` from the upper corner
  (componentwise min/max over modes and vertices of ``D``). These are exact box hulls for any
  ``dt``, so long steps (few re-griddings) stay tight. Integrated with RK4; between integration
  nodes the excursion is bounded by the tent bound with derivative samples at the nodes.

- The within-step excursion (hitting ``S`` between samples) is covered by the tube test over
  ``substeps`` boxes per step; a Box target is intersected exactly, a grid target by cells.
- Outward rounding: a successor box is safe only if every cell it meets (interior overlap; a
  box that only touches a face is covered by the cell on its side) is safe; target cells are
  those whose closed box meets ``S``.
- Bounded domain: a successor leaving the cover is captured, unless it lies inside a box of
  ``safe_states`` (the user asserts those states are safe for ever, e.g. past the conflict zone
  with positive speeds, or at rest); a tube is tested against a Box target exactly, also
  beyond the grid. ``state_bounds`` (an invariant box,
  e.g. the speed saturation) clips enclosures to where states can be.

What is over-approximated: the adversary gains the cell width at every step (re-gridding), the
box hull of each enclosure piece, and the Lipschitz/excursion bounds; the controller loses its
freedom between samples and between control samples. All of it enlarges the capture set.

Not covered by a proof: the RK4 error of the monotone enclosure (``tolerance="auto"`` inflates
by twice a step-doubling estimate, per control sample and axis), floating-point rounding (give a
numeric ``tolerance``), and the Lipschitz matrix when it is estimated from grid differences
(``lipschitz=None``; exact for piecewise-affine ``f`` whose kinks are on nodes).
A node-level refinement (:meth:`GridPre.node_level`) re-does the last
step from the node point instead of the whole cell: sound on nodes (only), and tighter.

Performance: enclosures are NumPy-vectorised per *block* of decoupled coordinates
(``blocks``: the intersection's two vehicles give two 2-D blocks, so the 4-D enclosures cost two
2-D ones); the sweeps are numba kernels (``@njit(cache=True)``).

Hold certificate (``hold_horizon``): a cell is also safe when some control sample, held for
ever, keeps the monotone enclosure of the cell off the target until the enclosure box is
robustly invariant (lower corner a sub-, upper corner a super-equilibrium of the Kamke
envelopes); no re-gridding, so resting states do not drift into the capture set
(docs/grid.md, "hold certificate"). On by default with the monotone enclosure
(``hold_horizon="auto"``: the horizon is measured from the model, ``GridPre.hold_choice``);
:func:`conservatism` / :meth:`GridPre.conservatism` say how much of a result hangs on the
grid.

Package layout: :mod:`~hmhs.pre.grid.settings` (the frozen settings),
:mod:`~hmhs.pre.grid.targets` (target splitting, rounding, :class:`GridCapture`),
:mod:`~hmhs.pre.grid.enclosures` (enclosure helpers), :mod:`~hmhs.pre.grid.kernels` (numba),
:mod:`~hmhs.pre.grid.operator` (:class:`GridPre`). The supervisor's admissibility test is in
:mod:`hmhs.supervisor.grid`.
"""

from hmhs.pre.grid.enclosures import boxes_inside, kuhn_simplices, lipschitz_box_bits
from hmhs.pre.grid.kernels import box_counts, prefix_sum
from hmhs.pre.grid.operator import GridEdgeWarning, GridPre, grid_pre, grid_pre_operator
from hmhs.pre.grid.settings import GridPreSettings
from hmhs.pre.grid.targets import GridCapture, conservatism, target_cells, target_parts

__all__ = [
    "GridCapture",
    "GridEdgeWarning",
    "GridPre",
    "GridPreSettings",
    "conservatism",
    "grid_pre",
    "grid_pre_operator",
    "target_cells",
    "box_counts",
    "boxes_inside",
    "kuhn_simplices",
    "lipschitz_box_bits",
    "prefix_sum",
    "target_parts",
]
