"""Oscillatory shear at the paper's parameters: amplitude sweep (the yielding transition, where
G' and G'' cross), frequency sweeps, Lissajous loops (docs/protocols.md).

    python examples/oscillatory_sweeps.py              # 32 x 32, 3 seeds, ~5 minutes on 2 cores
    python examples/oscillatory_sweeps.py --quick      # seconds (used by the tests)
    python examples/oscillatory_sweeps.py --workers 2  # on a local Dask cluster
"""

from __future__ import annotations

import argparse
import contextlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import epmflow  # noqa: E402
from epmflow.analysis.oscillatory import amplitude_sweep, frequency_sweep  # noqa: E402
from epmflow.plotting.protocols import plot_lissajous, plot_moduli_sweep  # noqa: E402
from epmflow.sweep import local_client, run_points  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny runs")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    n, cycles, seeds = 32, 10, args.seeds
    amplitudes = [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.6, 1.0]
    freqs = [0.01, 0.03, 0.1, 0.3, 1.0]
    if args.quick:
        n, cycles, seeds = 12, 4, 1
        amplitudes, freqs = [0.1, 0.3, 0.6, 1.0], [0.1, 1.0]
    omega = 0.1
    cfg = epmflow.default_config().replace(
        lattice={"lx": n, "ly": n},
        loading={"protocol": "oscillatory", "angular_frequency": omega},
        oscillatory={"transient_cycles": 2.0})
    period = lambda w: 2 * 3.141592653589793 / w  # noqa: E731
    client = local_client(args.workers) if args.workers > 1 else contextlib.nullcontext()
    with client as cl:
        amp_runs = run_points(
            cfg.replace(run={"t_end": (cycles + 2) * period(omega)}),
            [{"loading": {"strain_amplitude": a}} for a in amplitudes], seeds, client=cl,
            desc="amplitudes")
        freq_runs = {}
        for g0 in (0.05, 0.2):
            freq_runs[g0] = run_points(
                cfg, [{"loading": {"strain_amplitude": g0, "angular_frequency": w},
                       "run": {"t_end": (cycles + 2) * period(w)}} for w in freqs], seeds,
                client=cl, desc=f"frequencies at {g0:g}")
    amp = amplitude_sweep(amp_runs)
    print(f"# amplitude sweep, omega = {omega:g}, {n} x {n}, {seeds} seeds, {cycles} cycles")
    print(f"{'gamma0':>7} {'G_prime':>16} {'G_second':>16} {'phase deg':>9}")
    for i in range(amp.sizes["strain_amplitude"]):
        p = amp.isel(strain_amplitude=i)
        print(f"{float(p.strain_amplitude):7.3g} {float(p.storage_modulus):8.4f} +- "
              f"{float(p.storage_modulus_sem):.4f} {float(p.loss_modulus):8.4f} +- "
              f"{float(p.loss_modulus_sem):.4f} {float(p.phase_angle):9.2f}")
    a = amp.attrs
    print(f"crossover: strain {a['crossover_strain']:.4f} +- {a['crossover_strain_err']:.4f}, "
          f"stress {a['crossover_stress']:.4f} +- {a['crossover_stress_err']:.4f} "
          f"({a.get('crossover_note', '')})")
    for g0, runs in freq_runs.items():
        fs = frequency_sweep(runs)
        print(f"# frequency sweep, gamma0 = {g0:g}")
        for i in range(fs.sizes["angular_frequency"]):
            p = fs.isel(angular_frequency=i)
            print(f"{float(p.angular_frequency):7.3g} {float(p.storage_modulus):8.4f} +- "
                  f"{float(p.storage_modulus_sem):.4f} {float(p.loss_modulus):8.4f} +- "
                  f"{float(p.loss_modulus_sem):.4f}")
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), constrained_layout=True)
    plot_moduli_sweep(amp, ax=axes[0])
    pick = {round(float(r.attrs["strain_amplitude"]), 6): r for r in amp_runs[::seeds]}
    shown = (amplitudes[1], amplitudes[-3], amplitudes[-1])
    for g0 in shown:
        plot_lissajous(pick[round(g0, 6)], ax=axes[1])
        plot_lissajous(pick[round(g0, 6)], ax=axes[2], against="shear_rate")
    for ax in axes[1:]:
        ax.set_title("last cycle, gamma0 = " + ", ".join(f"{g:g}" for g in shown),
                     fontsize="small")
    fig.savefig("oscillatory.png", dpi=110)
    print("wrote oscillatory.png")


if __name__ == "__main__":
    main()
