"""Coarse-grained convection in simple shear: the flow curve with and without it, and the
artificial pinning of slow streamlines without the random offset (docs/protocols.md).

    python examples/convection_flow_curve.py              # 32 x 32, 4 seeds, a few minutes
    python examples/convection_flow_curve.py --quick      # seconds (used by the tests)
"""

from __future__ import annotations

import argparse
import contextlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import epmflow  # noqa: E402
from epmflow.analysis.flowcurve import run_flow_curve  # noqa: E402
from epmflow.plotting import plot_flow_curve  # noqa: E402
from epmflow.sweep import local_client, run_points  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny runs")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    n, seeds = 32, args.seeds
    rates = [1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0]
    pin_rate, pin_strain = 1e-3, 20.0
    base = epmflow.default_config().replace(lattice={"lx": n, "ly": n})
    if args.quick:
        n, seeds, rates, pin_strain = 12, 1, [0.03, 0.1, 0.3, 1.0], 2.0
        base = base.replace(lattice={"lx": n, "ly": n},
                            flowcurve={"strain_total": 2.0, "strain_transient": 0.5,
                                       "min_duration": 20.0})
    curves = {}
    client = local_client(args.workers) if args.workers > 1 else contextlib.nullcontext()
    with client as cl:
        for name, conv in (("without", False), ("with", True)):
            curves[name] = run_flow_curve(base.replace(convection={"enabled": conv}),
                                          rates=rates, seeds=seeds, client=cl,
                                          progress=False)
        pin = run_points(base.replace(loading={"shear_rate": pin_rate},
                                      run={"t_end": pin_strain / pin_rate},
                                      convection={"enabled": True}),
                         [{"convection": {"random_offset": r}} for r in (True, False)], seeds,
                         client=cl, desc="pinning")
    a, b = curves["without"], curves["with"]
    print(f"# flow curve {n} x {n}, {seeds} seeds, strain 6: without / with convection")
    print(f"{'rate':>8} {'without':>18} {'with':>18} {'diff':>9} {'diff/err':>8} "
          f"{'plastic without':>16} {'with':>8}")
    for i, r in enumerate(a.shear_rate.values):
        d = float(b.stress[i] - a.stress[i])
        e = float(np.hypot(a.stress_sem[i], b.stress_sem[i]))
        print(f"{r:8.1e} {float(a.stress[i]):.5f} +- {float(a.stress_sem[i]):.5f} "
              f"{float(b.stress[i]):.5f} +- {float(b.stress_sem[i]):.5f} {d:+9.5f} "
              f"{d / e:8.1f} {float(a.plastic_fraction[i]):16.5f} "
              f"{float(b.plastic_fraction[i]):8.5f}")
    for name, c in curves.items():
        if "hb_n" in c.attrs:
            print(f"HB {name} convection: sigma_d = {c.attrs['hb_sigma_d']:.4f} +- "
                  f"{c.attrs['hb_sigma_d_err']:.4f}, n = {c.attrs['hb_n']:.3f} +- "
                  f"{c.attrs['hb_n_err']:.3f}")
    print(f"# pinning at rate {pin_rate:g}, strain {pin_strain:g}: yields per row against the "
          "row's affine speed |y - ly/2| (slow rows: the central quarter)")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    plot_flow_curve(a, ax=axes[0])
    axes[0].errorbar(b.shear_rate, b.stress, yerr=b.stress_sem, fmt="s", ms=3, color="C1",
                     label="with convection")
    axes[0].legend(fontsize="small")
    for k, offset in enumerate((True, False)):
        group = pin[k * seeds:(k + 1) * seeds]
        counts = np.array([d.yield_count.values for d in group])
        stress = np.mean([float(d.mean_stress_xy[d.sizes["time"] // 2:].mean()) for d in group])
        per_row = counts.mean(axis=0)
        y = pin[0].y.values
        speed = np.abs(y - n / 2)
        slow = speed < n / 8
        ratio = counts[:, slow].mean(axis=1) / counts[:, ~slow].mean(axis=1)
        err = ratio.std(ddof=1) / np.sqrt(seeds) if seeds > 1 else float("nan")
        shifts = np.array([d.row_shift_count.values for d in group])
        print(f"random offset {offset!s:>5}: yields slow/other rows {ratio.mean():.4f} +- "
              f"{err:.4f}; shifts of the slow rows {shifts[:, slow].mean():.1f}, of the others "
              f"{shifts[:, ~slow].mean():.1f}; mean stress (second half) {stress:.5f}")
        axes[1].plot(y, per_row / per_row.mean(), "o-", ms=3,
                     label=f"random offset {'on' if offset else 'off'}")
    axes[1].set_xlabel("y [a]")
    axes[1].set_ylabel("yields per row / mean")
    axes[1].legend(fontsize="small")
    fig.savefig("convection.png", dpi=110)
    print("wrote convection.png")


if __name__ == "__main__":
    main()
