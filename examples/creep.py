"""Creep at imposed shear stress (the protocol ``shear_stress``) and the viscosity
bifurcation: steady flow above a critical stress, arrest below (docs/protocols.md).

    python examples/creep.py              # 32 x 32, 3 seeds, a few minutes on 2 cores
    python examples/creep.py --quick      # seconds (used by the tests)
"""

from __future__ import annotations

import argparse
import contextlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import epmflow  # noqa: E402
from epmflow.analysis.transients import viscosity_bifurcation  # noqa: E402
from epmflow.plotting.protocols import plot_bifurcation, plot_creep  # noqa: E402
from epmflow.sweep import local_client, run_points  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny runs")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    n, seeds, t_end = 32, args.seeds, 4000.0
    stresses = [0.15, 0.17, 0.171, 0.172, 0.175, 0.18, 0.19, 0.2, 0.22, 0.25, 0.3, 0.4]
    if args.quick:
        n, seeds, t_end, stresses = 12, 1, 300.0, [0.15, 0.3, 0.5]
    cfg = epmflow.default_config().replace(
        lattice={"lx": n, "ly": n}, loading={"protocol": "shear_stress"},
        run={"t_end": t_end, "record_interval": 1.0})
    client = local_client(args.workers) if args.workers > 1 else contextlib.nullcontext()
    with client as cl:
        runs = run_points(cfg, [{"loading": {"shear_stress": s}} for s in stresses], seeds,
                          client=cl, desc="stresses")
    bif = viscosity_bifurcation(runs)
    print(f"# creep from a uniform stress, {n} x {n}, {seeds} seeds, t_end = {t_end:g}")
    print(f"{'stress':>7} {'final rate':>22} {'flowing':>8} {'fluidisation time':>22}")
    for i in range(bif.sizes["shear_stress"]):
        p = bif.isel(shear_stress=i)
        print(f"{float(p.shear_stress):7.3f} {float(p.final_rate):10.3e} +- "
              f"{float(p.final_rate_sem):9.2e} {float(p.flowing_fraction):8.2f} "
              f"{float(p.fluidisation_time):10.1f} +- {float(p.fluidisation_time_sem):8.1f}")
    a = bif.attrs
    print(f"critical stress between {a['critical_stress_low']:g} and "
          f"{a['critical_stress_high']:g} ({a.get('critical_stress_note', '')})")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    plot_creep(runs, ax=axes[0])
    plot_bifurcation(bif, ax=axes[1])
    fig.savefig("creep.png", dpi=110)
    print("wrote creep.png")


if __name__ == "__main__":
    main()
