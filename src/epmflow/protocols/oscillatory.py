r"""Oscillatory shear: the strain ``gamma(t) = gamma_0 sin(omega t)`` imposed on the periodic
lattice (``[loading] protocol = "oscillatory"``).

The drive
---------
Strain control (``G(0) = -1``, stress-free start, as ``shear_rate``) with a time-dependent
rate. The imposed strain is exact on the step grid: the step from ``t_k = k dt`` to
``t_{k+1}`` imposes the increment ``Delta gamma_k = gamma(t_{k+1}) - gamma(t_k)``, i.e. the
rate ``Delta gamma_k / dt`` and ``Sigma_ext_dot = (0, mu Delta gamma_k / dt)`` over the step
(rather than ``gamma_0 omega cos(omega t_k)``, whose Euler sum drifts from ``gamma(t)`` by
``O(dt)``). So the recorded strain is ``gamma_0 sin(omega t)`` to round-off at every sample,
and a lattice in which no block yields carries ``mu gamma(t)`` exactly: ``G' = mu``,
``G'' = 0`` to round-off (the elastic limit, a test). The drive changes every step, so the
thinned segments and the event-driven jumps leave these runs to the dense and sparse steps.

Recording and analysis
----------------------
The series are recorded ``[oscillatory] samples_per_cycle`` times per period (a whole number
of steps per sample; this replaces ``run.record_interval``). At the end of the run the first
harmonic (``G'``, ``G''``, with standard errors over cycles) and the odd higher harmonics of
``[oscillatory] harmonics`` are fitted to the samples after ``transient_cycles`` periods, with
basis functions averaged over the samples' steps exactly like the stress
(:func:`epmflow.analysis.oscillatory.oscillatory_moduli`); the Dataset holds them as 0-d
variables ``storage_modulus``, ``loss_modulus`` (NaN, with the attribute ``moduli_note``, when
the run holds less than one whole cycle after the transient).
"""

from __future__ import annotations

import math

import numpy as np

from ..drive import Drive
from .shear import SimpleShear

__all__ = ["Oscillatory"]


class Oscillatory(SimpleShear):
    name = "oscillatory"
    summary = "oscillatory shear, strain gamma_0 sin(omega t)"
    own_fields = ("oscillatory", "loading.strain_amplitude", "loading.angular_frequency")
    mean_mode = "strain"
    strain_controlled = True

    def __init__(self, config):
        super().__init__(config)
        load = config.loading
        self.strain_amplitude = float(load.strain_amplitude)
        self.angular_frequency = float(load.angular_frequency)
        self.period = 2.0 * math.pi / self.angular_frequency
        self.mu = float(config.material.mu)

    def strain_at(self, step: int) -> float:
        """The imposed strain at the end of ``step`` steps."""
        return self.strain_amplitude * math.sin(self.angular_frequency * step * self.dt)

    def drive(self, step: int) -> Drive:
        rate = (self.strain_at(step + 1) - self.strain_at(step)) / self.dt
        return Drive.at_rate(rate, self.mu, steps=1)

    def sample_interval(self) -> float:
        per = self.config.oscillatory.samples_per_cycle
        return max(1, round(self.period / (per * self.dt))) * self.dt

    def attrs(self) -> dict:
        osc = self.config.oscillatory
        return {"strain_amplitude": self.strain_amplitude,
                "angular_frequency": self.angular_frequency, "period": self.period,
                "transient_cycles": osc.transient_cycles}

    def postprocess(self, ds):
        """Add the moduli and harmonics of the recorded series (module docstring)."""
        from ..analysis.oscillatory import oscillatory_moduli

        osc = self.config.oscillatory
        harmonics = tuple(sorted({1, *osc.harmonics}))
        try:
            res = oscillatory_moduli(ds, transient_cycles=osc.transient_cycles,
                                     harmonics=harmonics)
        except ValueError as err:
            nan = {"units": "sigma_y"}
            for name, ln in (("storage_modulus", "storage modulus G' (first harmonic)"),
                             ("loss_modulus", "loss modulus G'' (first harmonic)")):
                ds[name] = ((), np.nan, {**nan, "long_name": ln})
            ds.attrs["moduli_note"] = str(err)
            return ds
        keep = [v for v in res.data_vars if v not in ds.data_vars]
        out = ds.merge(res[keep], combine_attrs="override")
        for key in ("window_start", "window_end", "n_samples"):
            out.attrs[f"moduli_{key}"] = res.attrs[key]
        out.attrs["moduli_unresolved_harmonics"] = (
            ", ".join(str(h) for h in res.attrs["unresolved_harmonics"]) or "none")
        return out

    def describe(self) -> str:
        return (f"oscillatory shear, strain amplitude {self.strain_amplitude:g}, angular "
                f"frequency {self.angular_frequency:g}")
