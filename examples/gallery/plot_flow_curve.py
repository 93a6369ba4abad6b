"""
Flow curve and Herschel-Bulkley fit
===================================

The steady shear stress at imposed shear rates (the paper's Fig. 5) and its
Herschel-Bulkley fit ``sigma = sigma_d + (rate tau_HB)^n``, on a small lattice.
docs/flowcurve.md has the paper-sized curve (32 x 32 and larger, 9 rates).
"""

import epmflow
from epmflow.analysis.flowcurve import fit_herschel_bulkley, run_flow_curve
from epmflow.plotting import plot_flow_curve

cfg = epmflow.default_config().replace(
    lattice={"lx": 12, "ly": 12},
    flowcurve={"strain_total": 2.0, "strain_transient": 0.5, "min_duration": 20.0})
rates = [0.03, 0.1, 0.3, 1.0]
ds = run_flow_curve(cfg, rates=rates, seeds=1, progress=False)
for r, s, e in zip(ds.shear_rate.values, ds.stress.values, ds.stress_sem.values,
                   strict=True):
    print(f"rate {r:6.3g}: stress {s:.4f} +- {e:.4f}")

# %%
# The fit over all rates (the curve's ``hb_*`` attributes hold the same):
fit = fit_herschel_bulkley(ds.shear_rate, ds.stress)
print(fit.summary())
ax = plot_flow_curve(ds)
