"""Analyses made after (or beside) a run: flow curves and fits, responses, the new protocols'
moduli and transients, and the channel's cooperativity (bulk predictions, the fluidity
equation, the Babel number); the Couette cell's critical radius and localisation are in
:mod:`epmflow.analysis.couette_cell`."""

from .cooperativity import (
    babel_number,
    bulk_plateau,
    bulk_prediction,
    bulk_shear_rate,
    collect_babel,
    fit_channel_xi0,
    fit_xi0,
    plastic_fraction_vs_fluidity,
    power_law_xi,
    relative_deviation,
    solve_fluidity,
)

__all__ = ["bulk_shear_rate", "bulk_plateau", "bulk_prediction", "solve_fluidity",
           "power_law_xi", "fit_xi0", "fit_channel_xi0", "babel_number", "relative_deviation",
           "collect_babel", "plastic_fraction_vs_fluidity"]
