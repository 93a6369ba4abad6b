r"""Fictitious plastic events along the walls as mechanical noise sources (paper: section "A
specific rheology near the walls?", subsection "Fictitious plastic events along the wall as
mechanical noise sources"; Figs. 17 and 18).

The set-up
----------
Walls on the centre lines of inert wall rows (``[channel] walls = "centre"``: rows 0 and
``ly - 1`` never yield). On each wall row ``n = round(phi lx)`` blocks (``phi = [channel]
noise_fraction``, the paper: 1/3), drawn at random without replacement, independently on the
two walls, are *sources*: they carry a constant plastic stress rate

.. math::  s^{\rm fict}_{xy} = \pm A, \qquad s^{\rm fict}_{xx} = 0,

(``A = [channel] noise_amplitude``) with the sign of the macroscopic shear stress of their wall
(the sign of ``grad_p (y - ly/2)``: ``-`` on the lower wall and ``+`` on the upper one for the
paper's ``grad_p > 0``), i.e. they deform plastically along the shear of the flow, as a
plastic block there would. The source is added to the plastic source of the lattice
(eq. Master_eq),

.. math::  \partial_t \sigma = G * (n \sigma / \tau + s^{\rm fict}),

through the same wall-bounded propagator, so mechanical equilibrium holds: with as many sources
of each sign the streamwise mean of the response vanishes on every row (the propagator's
``p = 0`` mode is minus the area-weighted mean source), and the streamwise-mean stress profile
stays the linear ``grad_p (y - ly/2)``.

Amplitude convention
--------------------
``A`` is a plastic *stress* rate, the quantity of the model's source ``s = n sigma / tau =
2 mu eps_pl_dot`` (Fig. 18's caption: "release a constant plastic stress
sigma_dot_xy = 4.5 per unit time"). The caption of Fig. 17 writes the same intensity as a
strain rate, ``eps_dot_xy = +-4.5``, and the text "about 5"; a plastic strain rate ``e`` is
``A = 2 mu e`` (``e = 4.5``: ``noise_amplitude = 9`` at ``mu = 1``).

Effect on the channel's observables
-----------------------------------
The sources are plastic strain of the wall rows' inner halves, so the streamline velocities
(Appendix B, :func:`~epmflow.hooks.convection.line_velocity`) include them: the wall rows'
plastic shear rate gains ``+-phi A / mu`` (``n A / (lx mu)`` exactly), which, with the walls
at rest, adds a uniform velocity ``phi A / (2 mu)`` to every row of the medium along the flow
(an apparent wall slip: the medium slides past the sources, and convection moves it relative
to them). The local shear rate of the medium's rows includes the sources' response
``G * s_fict``; the wall rows' own local shear rate does not include the source itself
(``shear_rate_mean`` and ``shear_rate_fluctuation`` on rows 0 and ``ly - 1`` are the rate of
the elastic wall blocks; read the medium's rows ``1 .. ly - 2``).

Implementation
--------------
The response ``R = G * s_fict`` is computed once per source pattern (the propagator's work
array is saved and restored around it) and added to the step's response before the Euler
update (:meth:`WallNoise.before_update`): by linearity this is the propagator applied to the
total source, up to round-off. After the update the wall rows' per-row plastic sums get the
sources (for the velocities of the channel hook, which runs next). With
``[channel] noise_reshuffle_interval = T > 0`` the pattern is redrawn at every multiple of
``T``; pattern ``k`` (``k = step // round(T / dt)``) comes from its own generator,
``default_rng(SeedSequence(seed, spawn_key=(0, k)))`` (the ``k``-th child of the first child of
the run's :class:`~numpy.random.SeedSequence`): the run's own generator and pool are never
touched, and a restart needs only ``k`` and the pattern, which the checkpoint saves.
"""

from __future__ import annotations

import numpy as np

from ..drive import Drive
from .base import StepHook

__all__ = ["WallNoise", "noise_on", "source_pattern"]

NOISE_CHILD = 0  # the run's SeedSequence child that seeds the patterns


def noise_on(config) -> bool:
    """Whether ``config`` has wall noise (``[channel] noise_fraction`` and ``noise_amplitude``
    both > 0; ``Config`` checks that it then is a channel with centre walls)."""
    cc = config.channel
    return (config.loading.protocol == "channel" and cc.noise_fraction > 0
            and cc.noise_amplitude > 0)


def source_pattern(seed: int, k: int, lx: int, count: int) -> np.ndarray:
    """Source columns of pattern ``k``: ``(2, count)`` int64, the lower wall's then the upper
    wall's, each drawn without replacement and sorted."""
    ss = np.random.SeedSequence(seed, spawn_key=(NOISE_CHILD, int(k)))
    rng = np.random.default_rng(ss)
    return np.stack([np.sort(rng.choice(lx, size=count, replace=False)) for _ in range(2)])


class WallNoise(StepHook):
    """Constant fictitious plastic sources on the wall rows (see the module docstring).

    Parameters
    ----------
    sim : Simulation
        A channel with centre walls.
    amplitude : float, optional
        Overrides ``[channel] noise_amplitude`` (tests: ``0`` adds exact zeros).

    Attributes
    ----------
    columns : ndarray, shape (2, n), int64
        Source columns of the lower and the upper wall row.
    sign : ndarray, shape (2,)
        Sign of the sources on the lower and the upper wall.
    source : ndarray, shape (2, ly, lx)
        The fictitious source ``(s_xx, s_xy)`` of the current pattern.
    response : ndarray, shape (2, ly, lx)
        ``G * source``.
    """

    name = "wallnoise"
    needs = frozenset({"every_step", "adds_sources"})

    def __init__(self, sim, amplitude: float | None = None):
        super().__init__(sim)
        cfg = sim.config
        cc = cfg.channel
        ly, lx = sim.shape
        self.ly, self.lx = ly, lx
        self.amplitude = float(cc.noise_amplitude if amplitude is None else amplitude)
        self.fraction = float(cc.noise_fraction)
        self.count = max(1, int(round(self.fraction * lx)))
        self.seed = int(cfg.run.seed)
        interval = float(cc.noise_reshuffle_interval)
        self.reshuffle_steps = max(1, int(round(interval / sim.dt))) if interval > 0 else 0
        grad_p = float(getattr(sim.protocol, "grad_p", 0.0))
        up = 1.0 if grad_p >= 0 else -1.0  # the sign of grad_p (y - ly/2) on the upper wall
        self.sign = np.array([-up, up])
        self.pattern = 0
        self.source = np.zeros((2, ly, lx))
        self.response = np.zeros((2, ly, lx))
        self._rxx = self.response[0].reshape(-1)
        self._rxy = self.response[1].reshape(-1)
        self.row_sum = np.zeros(2)  # tau * sum of the sources' s_xy on each wall row
        self.tau = float(sim.material.tau)
        self._draw(sim.state.step // self.reshuffle_steps if self.reshuffle_steps else 0)

    # -- the pattern ----------------------------------------------------------------------
    def _draw(self, k: int) -> None:
        self._set(int(k), source_pattern(self.seed, k, self.lx, self.count))

    def _set(self, k: int, columns: np.ndarray) -> None:
        self.pattern = k
        self.columns = np.asarray(columns, dtype=np.int64).reshape(2, -1)
        src = self.source
        src[...] = 0.0
        for w, row in enumerate((0, self.ly - 1)):
            src[1, row, self.columns[w]] = self.sign[w] * self.amplitude
        self.row_sum[:] = self.tau * src[1, (0, self.ly - 1)].sum(axis=1)
        prop = self.sim.propagator
        saved = prop.buffer.copy()  # (the next step's source n sigma / tau)
        self.response[...] = prop.apply(src)
        prop.buffer[...] = saved

    # -- hooks ----------------------------------------------------------------------------
    def before_update(self, drive: Drive) -> None:
        """Add ``G * s_fict`` to the step's response."""
        work = self.sim.work
        np.add(work.wxx, self._rxx, out=work.wxx)
        np.add(work.wxy, self._rxy, out=work.wxy)

    def after_update(self, drive: Drive) -> None:
        """The sources in the wall rows' plastic sums (the channel's velocities); redraw."""
        work = self.sim.work
        work.row_plastic_xy[0] += self.row_sum[0]
        work.row_plastic_xy[-1] += self.row_sum[1]
        if self.reshuffle_steps and self.sim.state.step % self.reshuffle_steps == 0:
            self._draw(self.sim.state.step // self.reshuffle_steps)

    # -- checkpoint -----------------------------------------------------------------------
    def get_state(self) -> dict[str, np.ndarray]:
        return {"pattern": np.array([self.pattern], dtype=np.int64),
                "columns": self.columns.copy()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        self._set(int(np.asarray(state["pattern"]).ravel()[0]), state["columns"])

    def attrs(self) -> dict:
        return {"noise_fraction": self.fraction, "noise_amplitude": self.amplitude,
                "noise_sources_per_wall": self.count,
                "noise_reshuffle_interval": self.sim.config.channel.noise_reshuffle_interval,
                "noise_convention": "noise_amplitude is the plastic stress rate |s_xy| = "
                                    "2 mu |eps_pl_dot_xy| of each source, with the sign of "
                                    "its wall's shear stress"}
