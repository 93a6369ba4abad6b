"""Plane Couette flow (upper wall moving, no pressure gradient) against the periodic
simple-shear flow curve: the stress is uniform across the gap; away from the walls the local
shear rate and the stress should sit on the bulk flow curve; near the walls the rate may
localise (docs/protocols.md).

Both geometries are run with convection (the Couette default; forced on in simple shear), so
that the comparison is between the same dynamics.

    python examples/couette.py              # width 16, lx 64, 2 seeds, a few minutes
    python examples/couette.py --quick      # seconds (used by the tests)
"""

from __future__ import annotations

import argparse
import contextlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import epmflow  # noqa: E402
from epmflow.analysis.flowcurve import batch_sem, run_flow_curve  # noqa: E402
from epmflow.sweep import local_client, run_points  # noqa: E402


def bulk_stress(fc, rate):
    """The flow curve's stress at ``rate`` (log-log interpolation) and its error."""
    lr = np.log(fc.shear_rate.values)
    ls = np.log(fc.stress.values)
    s = float(np.exp(np.interp(np.log(rate), lr, ls)))
    rel = np.interp(np.log(rate), lr, fc.stress_sem.values / fc.stress.values)
    return s, s * float(rel)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny runs")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    width, lx, seeds, strain = 16, 64, args.seeds, 12.0
    rates = [1e-2, 3e-2, 0.1]
    if args.quick:
        width, lx, seeds, strain, rates = 8, 16, 1, 4.0, [0.1]
    cpl = epmflow.default_config("channel").replace(
        lattice={"lx": lx, "ly": width}, loading={"protocol": "couette"},
        run={"record_interval": 5.0})
    points = [{"loading": {"wall_velocity": r * width},
               "run": {"t_end": strain / r}, "channel": {"transient": 3.0 / r}} for r in rates]
    client = local_client(args.workers) if args.workers > 1 else contextlib.nullcontext()
    with client as cl:
        runs = run_points(cpl, points, seeds, client=cl, desc="couette")
        fc_rates = sorted({r * f for r in rates for f in (0.5, 1.0, 2.0)})
        fc = run_flow_curve(epmflow.default_config().replace(
            lattice={"lx": 32, "ly": 32}, convection={"enabled": True}),
            rates=fc_rates, seeds=seeds, client=cl, progress=False)
    print(f"# plane Couette, width {width}, lx {lx}, {seeds} seeds; bulk flow curve 32 x 32, "
          "both with convection")
    print(f"{'V/W':>6} {'stress':>17} {'centre rate':>20} {'bulk stress there':>18} "
          f"{'diff/err':>8} {'wall/centre rate':>16}")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    for i, r in enumerate(rates):
        group = runs[i * seeds:(i + 1) * seeds]
        stress = np.array([float(d.line_stress_xy.mean()) for d in group])
        spread = np.array([float(np.ptp(d.line_stress_xy.values)) for d in group])
        st_run = [batch_sem(d.mean_stress_xy.sel(time=slice(3.0 / r, None)).values)
                  for d in group]
        rate_prof = np.array([d.shear_rate_mean.values for d in group])
        centre = slice(width // 4, width - width // 4)
        c_rates = rate_prof[:, centre].mean(axis=1)
        c_rate, c_err = c_rates.mean(), (c_rates.std(ddof=1) / np.sqrt(seeds)
                                         if seeds > 1 else np.nan)
        s_mean = stress.mean()
        s_err = np.sqrt(sum(e ** 2 for _, e in st_run)) / seeds
        b, b_err = bulk_stress(fc, c_rate)
        # the bulk stress also moves with the error of the centre rate (slope of the curve)
        slope = bulk_stress(fc, c_rate * 1.01)[0] / b - 1.0
        b_err = np.hypot(b_err, b * slope / 0.01 * (c_err / c_rate if np.isfinite(c_err)
                                                     else 0.0))
        wall = rate_prof[:, [0, -1]].mean()
        print(f"{r:6.3g} {s_mean:.4f} +- {s_err:.4f} {c_rate:.5f} +- {c_err:.5f} "
              f"{b:9.4f} +- {b_err:.4f} {(s_mean - b) / np.hypot(s_err, b_err):8.2f} "
              f"{wall / c_rate:16.3f}   (gap stress spread {spread.max():.1e})")
        y = group[0].y.values
        axes[0].plot(y, rate_prof.mean(axis=0) / r, "o-", ms=3, label=f"V/W = {r:g}")
        v = np.array([d.velocity_mean.values for d in group]).mean(axis=0)
        axes[1].plot(y, v / (r * width), "o-", ms=3, label=f"V/W = {r:g}")
    axes[0].set_xlabel("y [a]")
    axes[0].set_ylabel(r"local shear rate / (V/W)")
    axes[1].plot([0, width], [0, 1], "k:", lw=0.8, label="affine")
    axes[1].set_xlabel("y [a]")
    axes[1].set_ylabel("velocity / V")
    for ax in axes:
        ax.legend(fontsize="small")
    fig.savefig("couette.png", dpi=110)
    print("wrote couette.png")


if __name__ == "__main__":
    main()
