"""
Start-up and relaxation
=======================

Start-up shear from a stress-free state (the stress overshoots its steady value before it
flows) and relaxation after the cessation of shear (the stress decays to a residual value
that the material keeps). A 12 x 12 lattice at rate 0.1; docs/protocols.md has the
paper-sized results against the rate and the waiting time.
"""

import matplotlib.pyplot as plt

import epmflow
from epmflow.analysis.transients import relaxation_analysis, startup_overshoot
from epmflow.plotting.protocols import plot_relaxation, plot_startup

base = epmflow.default_config().replace(
    lattice={"lx": 12, "ly": 12}, loading={"shear_rate": 0.1},
    run={"progress": False, "snapshots": False})
startup = epmflow.simulate(base.replace(loading={"protocol": "startup"}, run={"t_end": 40.0}))
o = startup_overshoot(startup)
overshoot = float(o.overshoot)
print(f"start-up: peak {float(o.peak_stress):.4f} at strain {float(o.peak_strain):.3g}, "
      f"steady {float(o.steady_stress):.4f}: overshoot {overshoot:.3f}")

# %%
# Relaxation: shear to strain 2, then rate 0 for 150 tau.
relax = epmflow.simulate(base.replace(loading={"protocol": "relaxation"},
                                      relaxation={"preshear_strain": 2.0},
                                      run={"t_end": 20.0 + 150.0}))
r = relaxation_analysis(relax)
residual_stress = float(r.residual_stress)
stress_before = float(r.stress_before)
print(f"relaxation: {stress_before:.4f} before, residual {residual_stress:.4f}, half "
      f"time {float(r.half_time):.3g} tau")

fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), constrained_layout=True)
plot_startup([startup], ax=axes[0])
plot_relaxation([relax], ax=axes[1])
