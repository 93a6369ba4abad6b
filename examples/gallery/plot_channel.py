"""
Channel flow: plug, fluctuations and the cooperativity length
=============================================================

Pressure-driven flow between no-slip walls (the paper's section "Channel flow"): the
time-averaged velocity profile with its plug (the rows where the stress is below the
dynamic yield stress), the shear-rate fluctuations that persist in the plug, and the fit of
the cooperativity length ``xi0`` of the fluidity equation to the measured fluidity against
the bulk flow curve (Fig. 10). Tiny sizes (widths 8 and 12, 50 tau); docs/channel.md and
docs/cooperativity.md have the paper's.
"""

import matplotlib.pyplot as plt

import epmflow
from epmflow.analysis.cooperativity import bulk_prediction, fit_channel_xi0
from epmflow.analysis.flowcurve import run_flow_curve
from epmflow.plotting import channel as chplot

runs = []
for width in (8, 12):
    cfg = epmflow.default_config("channel").replace(
        lattice={"lx": 16, "ly": width}, loading={"wall_stress": 0.6},
        run={"t_end": 50.0, "progress": False}, channel={"transient": 15.0})
    runs.append(epmflow.simulate(cfg))
for ds in runs:
    w = ds.sizes["y"]
    print(f"width {w}: max |v| = {float(abs(ds.velocity_mean).max()):.4f} a/tau, centre "
          f"shear-rate fluctuation {float(ds.shear_rate_fluctuation[w // 2]):.4f} 1/tau")

# %%
# The bulk flow curve (simple shear) predicts each row's shear rate from its stress; the
# rows below its dynamic yield stress form the plug.
flow = run_flow_curve(
    epmflow.default_config().replace(
        lattice={"lx": 8, "ly": 8},
        flowcurve={"strain_total": 1.5, "strain_transient": 0.5, "min_duration": 20.0}),
    rates=[1e-3, 1e-2, 0.1, 1.0], progress=False)
bulk = bulk_prediction(runs[-1], flow)
plug_half_width = float(bulk.plug_half_width)
print(f"plug half width (bulk prediction) {plug_half_width:.3g} blocks")

fit, points = fit_channel_xi0(runs, flow)
xi0 = fit.xi0
print(f"cooperativity length xi0 = {fit.xi0:.3g} +- {fit.xi0_err:.2g} blocks "
      f"({fit.n_points} rows)")

fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), constrained_layout=True)
chplot.plot_velocity_profile(runs, ax=axes[0])
chplot.plot_shear_rate_fluctuation(runs, ax=axes[1])
