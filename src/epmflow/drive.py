r"""The drive of a step and the one law of the macroscopic strain rate (paper: eq. Master_eq).

A :class:`Drive` says what loads the lattice during a step: the external stress rate
``Sigma_ext_dot = (ext_xx, ext_xy)`` added to every block (eq. Master_eq), and how the
macroscopic shear strain ``gamma`` advances. It is built by name, never positionally:

* :meth:`Drive.at_rate`: the macroscopic shear rate ``gamma_dot`` is imposed (strain control:
  simple shear at imposed rate, start-up, relaxation at rate 0, oscillatory shear, plane
  Couette). ``Sigma_ext_dot = (0, mu gamma_dot)``, the response of a purely elastic solid.
* :meth:`Drive.at_stress`: the macroscopic shear stress is imposed and changes at the rate
  ``Sigma_dot`` (creep with ``Sigma_dot = 0``, a stress ramp). ``Sigma_ext_dot = (0,
  Sigma_dot)``.
* :meth:`Drive.rest`: nothing drives the lattice through its mean (the channel, whose body
  force acts through a step hook).

The strain law
--------------
The macroscopic strain is the mean elastic strain plus the mean plastic strain. Under strain
control its rate is the imposed one. Otherwise it is the mean plastic shear rate ``pl_rate =
<n sigma_xy / tau_i> / mu`` plus the rate of the mean elastic strain, ``Sigma_dot / mu``
(the shear-rate protocol's elastic loading: a stress ``mu gamma`` for a strain ``gamma``):

.. math::

    \dot\gamma = \dot\gamma_{\rm imposed}
    \quad\text{or}\quad
    \dot\gamma = \langle n \sigma_{xy} / \tau_i \rangle / \mu + \dot\Sigma / \mu .

:func:`strain_rate` is this law, compiled; every stepping path's ledger closes a step with it
(:func:`epmflow.ledger.close_step`); :meth:`Drive.strain_rate` is the same function for
Python, and :data:`STRAIN_RATE_C` the same expression for the GPU's kernel source.
"""

from __future__ import annotations

from typing import NamedTuple

import numba

__all__ = ["Drive", "NEVER", "strain_rate", "STRAIN_RATE_C"]

NEVER = 1 << 62
"""A number of steps that never runs out (a drive that stays constant)."""


class Drive(NamedTuple):
    """What drives the lattice during a step (see the module docstring; build it with
    :meth:`at_rate`, :meth:`at_stress` or :meth:`rest`).

    Attributes
    ----------
    ext_xx, ext_xy : float
        The external stress rate ``Sigma_ext_dot`` added to every block (sigma_y / tau).
    imposed : bool
        Whether the macroscopic shear rate is imposed (strain control).
    imposed_rate : float
        The imposed macroscopic shear rate (1 / tau); 0 when not imposed.
    steps : int
        For how many steps from the current one the drive stays exactly this (:data:`NEVER`
        for a constant drive); the steppers that assume a constant drive take at most that
        many steps.
    elastic_rate : float
        Under stress control, the rate of the mean elastic strain ``Sigma_dot / mu``
        (1 / tau); 0 under strain control.
    """

    ext_xx: float
    ext_xy: float
    imposed: bool
    imposed_rate: float
    steps: int
    elastic_rate: float = 0.0

    @classmethod
    def at_rate(cls, rate: float, mu: float, steps: int = NEVER) -> Drive:
        """Strain control: the macroscopic shear rate ``rate`` is imposed;
        ``Sigma_ext_dot = (0, mu rate)``."""
        rate = float(rate)
        return cls(ext_xx=0.0, ext_xy=float(mu) * rate, imposed=True, imposed_rate=rate,
                   steps=int(steps), elastic_rate=0.0)

    @classmethod
    def at_stress(cls, stress_rate: float, mu: float, steps: int = NEVER) -> Drive:
        """Stress control: the mean shear stress changes at ``stress_rate`` (``Sigma_dot``;
        0 for creep); ``Sigma_ext_dot = (0, stress_rate)`` and the strain rate is the plastic
        rate plus ``stress_rate / mu``."""
        stress_rate = float(stress_rate)
        return cls(ext_xx=0.0, ext_xy=stress_rate, imposed=False, imposed_rate=0.0,
                   steps=int(steps), elastic_rate=stress_rate / float(mu))

    @classmethod
    def rest(cls, steps: int = NEVER) -> Drive:
        """No drive through the mean: no external stress rate, the strain rate is the
        plastic rate."""
        return cls(ext_xx=0.0, ext_xy=0.0, imposed=False, imposed_rate=0.0,
                   steps=int(steps), elastic_rate=0.0)

    @property
    def constant(self) -> bool:
        return self.steps >= NEVER

    def strain_rate(self, pl_rate: float) -> float:
        """The macroscopic shear rate of a step whose mean plastic rate is ``pl_rate``
        (:func:`strain_rate`, the module's law)."""
        return strain_rate.py_func(self, pl_rate)

    def same_law(self, other: Drive) -> bool:
        """Whether ``other`` drives the lattice identically (all but ``steps`` equal)."""
        return (self.ext_xx, self.ext_xy, self.imposed, self.imposed_rate,
                self.elastic_rate) == (other.ext_xx, other.ext_xy, other.imposed,
                                       other.imposed_rate, other.elastic_rate)


@numba.njit(inline="always", cache=True, nogil=True)
def strain_rate(drive, pl_rate):  # pragma: no cover - compiled (py_func for Python)
    """The macroscopic shear rate: the imposed one, or ``pl_rate + Sigma_dot / mu``."""
    return drive.imposed_rate if drive.imposed else pl_rate + drive.elastic_rate


STRAIN_RATE_C = "(imposed ? imposed_rate : pl_rate + elastic_rate)"
"""The same law as a C expression of ``imposed`` (int), ``imposed_rate``, ``pl_rate`` and
``elastic_rate`` (doubles), for kernels compiled elsewhere (the GPU backend); tested against
:func:`strain_rate`."""
