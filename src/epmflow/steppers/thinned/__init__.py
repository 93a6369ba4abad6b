r"""Thinned steps: the dense step's Markov chain at a cost set by the plastic blocks alone.

At low shear rates (and in quiet periods of any run) only a handful of blocks are plastic.
Their stresses must be followed step by step, but every other block only receives the
propagator's far field, and only its *yield rate* ever needs that stress. A thinned segment
follows the few plastic blocks exactly and leaves the elastic ones lazy, with their switches
drawn by Poisson thinning against a bound of their rate. The result is the same Markov chain
as dense stepping (the same law, not the same trajectory), with a cost per step of
``O(n_plastic^2)`` and ``O(N n_plastic)`` only at the ends of segments.

Linearity
---------
A segment starts at step ``k0`` from the field ``sigma(t_k0)`` with the list ``P`` of its
sources (the plastic blocks). The explicit Euler step is linear in the sources, so every block
obeys, exactly in exact arithmetic,

.. math::

    \sigma_i(t_m) = \sigma_i(t_{k0}) + \dot\Sigma^{\rm ext} (t_m - t_{k0})
                    + \sum_{l \in P} G_{il} A_l(m), \qquad
    A_l(m) = \sum_{k0 \le k < m} dt\, n_l(t_k) \sigma_l(t_k) / \tau,

with ``G_il`` the real-space propagator (the sparse step's columns, see
:mod:`epmflow.steppers.sparse`). The plastic blocks' stresses are stepped explicitly
(``sigma_P += dt (ext + G_PP s_P)``, ``O(n_p^2)``); any other block's stress is evaluated from
the formula only when it is needed (``O(n_p)``), and the whole field at the end of the segment
(``O(N n_p)``). Switches do not end a segment: a block that yields joins ``P`` with ``A = 0``;
a block that recovers stops accumulating, and its (now constant) column ``G_{.l} A_l`` is
folded into the start field (``O(N)``).

Thinning (why the switches are exact)
-------------------------------------
Dense stepping switches an elastic block in step ``m`` with probability
``p_m = 1 - exp(-l(sigma_i(t_m)) dt)``. Suppose ``l(sigma_i(t_m)) <= Lbar_i`` for every step of
the segment. Let a *dominating* chain fire with probability ``pbar = 1 - exp(-Lbar_i dt)`` per
step (the block's exponential clock run down by ``Lbar_i dt`` per step) and accept a firing in
step ``m`` with probability ``p_m / pbar``. Given the past, the block then switches in step
``m`` with probability ``pbar (p_m / pbar) = p_m``, independently of everything else: the same
chain (Lewis-Shedler thinning, in discrete time). The firing steps of the dominating chain are
known in advance (``ceil(clock / (Lbar dt))``), so nothing is done for a block until its
firing step; only then is its stress evaluated and the acceptance drawn. A rejected firing
draws a fresh clock (memorylessness). Whenever a bound changes (a new source, a new segment),
the block's dominating clock is first run down by what the old chain consumed: the remainder is
again an Exp(1) threshold independent of the past, so the new chain may start from it; the same
holds when the run leaves thinned steps for dense ones. Plastic blocks' recoveries are run
exactly, as in the dense step (their clocks run down by ``e(sigma) dt`` every step).

The bound
---------
``Lbar_i = l(Sbar_i)`` with (triangle inequality and convexity of the norm in ``t``)

.. math::

    |\sigma_i(t_m)| \le \bar S_i = \max(|\sigma_i(t_{k0})|,
        |\sigma_i(t_{k0}) + \dot\Sigma^{\rm ext} H dt|) + \sum_{l} \|G_{il}\| a_l,

the sum over every source the segment has held, valid while ``m - k0 <= H`` and
``|A_l(m)| <= a_l`` for every ``l`` (``||G_il||`` the spectral norm of the 2 x 2 block). The
segment checks both at the start of every step, and a recovering block's last step, and is
renewed (fresh start field, fresh bounds) before a step that would break them; it is also
renewed after ``RETIRED_MAX`` recoveries, whose budgets still inflate the bounds. A yielding
block adds its term to every ``Sbar_i`` (``O(N)``); a recovered block gets the bound of its
own stress plus the budgets still running. Choices (they change only the cost, never the law):
the horizon ``H`` keeps the drive's share ``|Sigma_ext_dot| H dt`` below ``DRIFT_TOL``; the
budgets are ``a_l = (|sigma_l| + BUDGET_FLOOR) BUDGET_TIME / tau`` (``BUDGET_TIME = 1``, the
length of an event). With no plastic block the segment jumps straight to the next firing step
(this replaces the event-driven jump and needs no quadrature; with a constant drive the bound
is the rate itself and the first firing is the dense step's activation).

Determinism and restarts
------------------------
A segment's bookkeeping (its start stresses, accumulated sources, bounds, dominating clocks and
firing steps) lives in the :class:`Segment` beside the state and is checkpointed with it, so a
segment does not end where a call or a run ends: the same seed gives the same trajectory
whatever the chunking, and a restart continues bit for bit. Between calls the
:class:`~epmflow.dynamics.State` is kept current (stresses evaluated, elastic clocks set to
their remaining values), so it is always a complete state from which dense stepping, or a new
Simulation, may continue.

Drives: a segment assumes the drive constant. The stepper takes at most ``drive.steps`` steps
(the steps before a time-dependent drive changes) and closes the segment at a change, so the
next one starts with the new drive (the clocks carry over: memorylessness); it leaves drives
that change more often than every :data:`~epmflow.steppers.base.MIN_STRETCH` steps
(oscillatory shear) to the dense and sparse steps.

Scope: periodic protocols whose step hooks need no more than the stepper provides (simple
shear at imposed rate or stress, start-up, relaxation, a stress ramp; convection is done
inside the segments with the hook's own kernels, and a segment ends before every shift of a
row); the channel's hooks need every block every step. Every step is closed in the run's
ledger (:func:`epmflow.ledger.close_step`, :func:`~epmflow.ledger.close_drift` for the
stretches with no plastic block), the elastic energy included (its bookkeeping:
:mod:`epmflow.steppers.thinned.segment`).

Layout: :mod:`~epmflow.steppers.thinned.segment` (the segment's arrays and kernels),
:mod:`~epmflow.steppers.thinned.steps` (one step, in pieces), and
:mod:`~epmflow.steppers.thinned.stepper` (the :class:`ThinnedStepper`). Random numbers: two pool
values per firing of a dominating clock, one per recovery. Tests: ``tests/test_thinned.py`` (the
lazy field against dense steps and against a replay of the switches with FFT steps,
activation-time laws, the steady state, independence of the chunking, restarts in
``tests/test_io.py``).
"""

from __future__ import annotations

from .segment import (
    BUDGET_FLOOR,
    BUDGET_TIME,
    DRIFT_TOL,
    Norms,
    Segment,
    auto_thinned_max,
    peek_segment,
)
from .stepper import ThinnedStepper
from .steps import thinned_steps

__all__ = ["ThinnedStepper", "Segment", "Norms", "auto_thinned_max", "thinned_steps",
           "peek_segment", "DRIFT_TOL", "BUDGET_TIME", "BUDGET_FLOOR"]
