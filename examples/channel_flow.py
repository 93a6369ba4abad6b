"""Channel flow at several widths: plug, velocity profiles, fluctuations, intermittency.

Reproduces the measurements behind the paper's Figs. 6-8 and 12-16 at sigma_w = 0.48 for
widths 6, 10, 16 and 24 (and Fig. 7 at width 12, sigma_w = 0.6), prints a table and saves the
figures as PNG files::

    python examples/channel_flow.py            # about 3 minutes on 2 cores
    python examples/channel_flow.py --quick    # a few seconds, tiny runs (used by the tests)
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import epmflow  # noqa: E402
from epmflow.analysis.cooperativity import plastic_fraction_vs_fluidity  # noqa: E402
from epmflow.plotting import channel as chplot  # noqa: E402
from epmflow.plotting import cooperativity as cplot  # noqa: E402


def run(width: int, wall_stress: float, t_end: float, lx: int, transient: float):
    cfg = epmflow.default_config("channel").replace(
        lattice={"lx": lx, "ly": width}, loading={"wall_stress": wall_stress},
        run={"t_end": t_end, "progress": False}, channel={"transient": transient})
    return epmflow.simulate(cfg)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny runs")
    args = ap.parse_args()
    t_end, lx, transient = (60.0, 24, 20.0) if args.quick else (3000.0, 128, 300.0)
    widths = (6, 10) if args.quick else (6, 10, 16, 24)
    runs = [run(w, 0.48, t_end, lx, transient) for w in widths]
    print(f"{'width':>5} {'max|v|':>8} {'v_max std/mean':>15} {'centre dgamma':>14} "
          f"{'centre plastic':>15}")
    for w, ds in zip(widths, runs, strict=True):
        c = slice(w // 2 - 1, w // 2 + 1)
        vm = ds.max_velocity.sel(time=slice(transient, None))
        print(f"{w:5d} {abs(ds.velocity_mean).max().item():8.4f} "
              f"{float(vm.std() / vm.mean()):15.3f} "
              f"{float(ds.shear_rate_fluctuation[c].mean()):14.4g} "
              f"{float(ds.line_plastic_fraction[c].mean()):15.3g}")
    angles = run(12, 0.6, t_end, lx, transient)
    figs = {
        "velocity_profiles.png": lambda ax: chplot.plot_velocity_profile(runs, ax=ax),
        "max_velocity.png": lambda ax: chplot.plot_max_velocity([runs[0], runs[-1]], ax=ax),
        "shear_rate_fluctuation.png": lambda ax: chplot.plot_shear_rate_fluctuation(runs, ax=ax),
        "plastic_vs_fluidity.png": lambda ax: cplot.plot_plastic_vs_fluidity(
            plastic_fraction_vs_fluidity(runs), ax=ax),
        "yield_angles.png": lambda ax: chplot.plot_yield_angles(angles, ax=ax, sigma_d=0.134),
    }
    for name, draw in figs.items():
        fig, ax = plt.subplots(figsize=(5, 3.6), constrained_layout=True)
        draw(ax)
        fig.savefig(name, dpi=110)
        plt.close(fig)
        print("wrote", name)


if __name__ == "__main__":
    main()
