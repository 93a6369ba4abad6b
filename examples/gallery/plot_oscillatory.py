"""
Oscillatory amplitude sweep: the yielding crossover
===================================================

Oscillatory shear ``gamma_0 sin(omega t)`` at increasing strain amplitude: the storage
modulus ``G'`` falls and the loss modulus ``G''`` rises until they cross (the yielding
transition). A 12 x 12 lattice, 5 periods at ``omega = 0.3`` (the first one discarded);
docs/protocols.md has the paper-sized sweep (32 x 32, 3 seeds, omega = 0.1).
"""

import epmflow
from epmflow.analysis.oscillatory import amplitude_sweep
from epmflow.plotting.protocols import plot_moduli_sweep
from epmflow.sweep import run_points

omega = 0.3
period = 2 * 3.141592653589793 / omega
cfg = epmflow.default_config().replace(
    lattice={"lx": 12, "ly": 12},
    loading={"protocol": "oscillatory", "angular_frequency": omega},
    run={"t_end": 5 * period, "snapshots": False}, oscillatory={"transient_cycles": 1.0})
amplitudes = [0.1, 0.3, 0.6, 1.0, 2.0]
runs = run_points(cfg, [{"loading": {"strain_amplitude": a}} for a in amplitudes], 1,
                  progress=False)
sweep = amplitude_sweep(runs)
for i in range(sweep.sizes["strain_amplitude"]):
    p = sweep.isel(strain_amplitude=i)
    print(f"gamma0 {float(p.strain_amplitude):5.2f}: G' = {float(p.storage_modulus):.4f}, "
          f"G'' = {float(p.loss_modulus):.4f}")
crossover_strain = sweep.attrs["crossover_strain"]
print(f"G' = G'' at strain amplitude {crossover_strain:.3g}")
ax = plot_moduli_sweep(sweep)
