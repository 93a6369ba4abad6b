"""Calibrate the model to measured emulsion flow curves: Mason, Bibette & Weitz (1996), Fig. 5
(monodisperse emulsions, volume fractions 0.55-0.65; rheopy-rheodata's ``mason1996_fig5``),
and check the calibration on a synthetic curve made by the model itself (docs/calibration.md).

    pip install -e ".[data]"                       # rheopy-rheodata, the measured curves
    python examples/calibrate_mason.py --workers 2  # ~8 minutes on 2 cores
    python examples/calibrate_mason.py --quick      # seconds (used by the tests)

Runs are kept in ``--dir`` (default ``calibration-runs``) and reused, so a second call only
redoes the analysis.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from importlib import resources
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import epmflow  # noqa: E402
from epmflow.analysis import calibration as cal  # noqa: E402
from epmflow.analysis.flowcurve import run_flow_curve  # noqa: E402
from epmflow.plotting.calibration import plot_calibration  # noqa: E402

JAMMED = ("phi_0.58", "phi_0.60", "phi_0.63", "phi_0.65")
TRUTH = {"sigma_uy": 0.21, "x_loc": 0.30, "x_res": 1.3}  # the synthetic check's parameters
TRUE_S, TRUE_T = 25.0, 0.0178


def mason_csv() -> Path:
    return Path(str(resources.files("rheodata.datasets") / "mason1996_fig5" / "data.csv"))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--quick", action="store_true")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--dir", default="calibration-runs")
    args = p.parse_args()
    folder = Path(args.dir)
    quick = args.quick
    lattice, points, rounds = (8, 12, 1) if quick else (16, 24, 3)
    curves = cal.load_flow_curve_csv(mason_csv())
    samples = ("phi_0.63",) if quick else JAMMED
    # the design's model rates: with --quick every other one (a decade apart) and the last
    # (the same span, 4.5 decades: the synthetic check's curve spans 4)
    design_rates = cal.CAL_RATES[::2] + cal.CAL_RATES[-1:] if quick else cal.CAL_RATES
    # the design's runs of a calibration (one folder per curve); with one round (--quick)
    # every curve's design is the same (the same box, design seed, lattice and rates), so
    # the curves share one folder and the synthetic check reuses the sample's runs
    design_dir = (lambda name: folder / "design") if rounds == 1 else (lambda name: folder / name)
    client_cm = contextlib.nullcontext(None)
    if args.workers > 1:
        from epmflow.sweep import local_client

        client_cm = local_client(args.workers)
    base = epmflow.default_config()
    rows = []
    with client_cm as client:
        # 1. the paper's parameters: how large a lattice the fit needs
        sizes = (8, 16) if quick else (16, 32, 64)
        paper = {n: run_flow_curve(base.replace(lattice={"lx": n, "ly": n}), cal.CAL_RATES, 1,
                                   client=client, progress=False,
                                   folder=folder / f"paper{n}") for n in sizes}
        ref = paper[sizes[-1]].stress.values
        print(f"lattice convergence at the paper's parameters (against {sizes[-1]} x "
              f"{sizes[-1]}): largest relative difference of the flow curve")
        for n in sizes[:-1]:
            d = np.abs(paper[n].stress.values / ref - 1)
            print(f"  {n} x {n}: {d.max():.4f} (rate {cal.CAL_RATES[int(d.argmax())]:g}); "
                  f"rms {np.sqrt(np.mean(d**2)):.4f}")
        # 2. scales only (the paper's parameters) for every sample, then the full fit
        print(f"{'sample':>9} {'fit':>6} {'S Pa':>13} {'T s':>17} {'sigma_uy':>14} "
              f"{'x_loc':>14} {'x_res':>12} {'rms':>6} {'chi2/dof':>8} {'s':>5}")
        full = {}
        for name in (curves if not quick else samples):
            sc = cal.fit_scales(paper[16 if not quick else 8], curves[name])
            rows.append((name, "scales", sc, None))
            print(f"{name:>9} {'scales':>6} {sc.stress_scale:7.3g} +- {sc.stress_scale_err:<4.2g}"
                  f" {sc.time_scale:8.3g} +- {sc.time_scale_err:<6.2g} {'':>14} {'':>14} "
                  f"{'':>12} {sc.rms_relative_residual:6.3f} {sc.chi2_reduced:8.2f}")
        for name in samples:
            t0 = time.perf_counter()
            res = cal.calibrate(curves[name], base, lattice=lattice, points=points,
                                rounds=rounds, rates=design_rates, client=client,
                                folder=design_dir(name))
            full[name] = res
            sc, v, e = res.scales, res.values, res.errors
            print(f"{name:>9} {'full':>6} {sc.stress_scale:7.3g} +- {sc.stress_scale_err:<4.2g}"
                  f" {sc.time_scale:8.3g} +- {sc.time_scale_err:<6.2g} "
                  f"{v['sigma_uy']:6.3f} +- {e['sigma_uy']:<5.2g} {v['x_loc']:6.3f} +- "
                  f"{e['x_loc']:<5.2g} {v['x_res']:5.2f} +- {e['x_res']:<4.2g} "
                  f"{sc.rms_relative_residual:6.3f} {res.chi2_reduced:8.2f} "
                  f"{time.perf_counter() - t0:5.0f}"
                  + (f"  at a bound: {', '.join(res.at_bound)}" if res.at_bound else ""))
        # 3. the synthetic check: the model's own curve, noise like the data's
        cfg = base.replace(lattice={"lx": lattice, "ly": lattice}, material=TRUTH,
                           run={"seed": 101})
        mrates = np.logspace(-2, 2, 13)
        truth = run_flow_curve(cfg, list(mrates * TRUE_T), 1, client=client, progress=False,
                               folder=folder / "synthetic-truth")
        rng = np.random.default_rng(3)
        noisy = TRUE_S * truth.stress.values * np.exp(0.03 * rng.standard_normal(mrates.size))
        t0 = time.perf_counter()
        syn = cal.calibrate(cal.measured_flow_curve(mrates, noisy, "synthetic"), base,
                            lattice=lattice, points=points, rounds=rounds,
                            rates=design_rates, client=client, folder=design_dir("synthetic"))
        wall = time.perf_counter() - t0
    print(f"synthetic check ({wall:.0f} s; 3 % noise, 13 points, truth: {TRUTH}, S = "
          f"{TRUE_S}, T = {TRUE_T}):")
    for k, t in TRUTH.items():
        print(f"  {k}: {syn.values[k]:.4f} +- {syn.errors[k]:.3g} (truth {t}, "
              f"{(syn.values[k] - t) / syn.errors[k]:+.2f} sigma)")
    for k, t, v, e in (("stress_scale", TRUE_S, syn.scales.stress_scale,
                        syn.scales.stress_scale_err),
                       ("time_scale", TRUE_T, syn.scales.time_scale,
                        syn.scales.time_scale_err)):
        print(f"  {k}: {v:.4g} +- {e:.3g} (truth {t}, {(v - t) / e:+.2f} sigma)")
    names = [*cal.NAMES, "log S", "log T"]
    print("  correlations: " + ", ".join(f"{names[i]}/{names[j]} {syn.correlation[i, j]:+.2f}"
                                         for i in range(5) for j in range(i + 1, 5)))
    # figures
    n = len(samples)
    fig, axes = plt.subplots(2, n, figsize=(3.4 * n, 5.2), squeeze=False,
                             height_ratios=(3, 1.3), sharex="col", constrained_layout=True)
    for i, name in enumerate(samples):
        res = full[name]
        ds = cal.calibration_dataset(curves[name], res.scales, res.rates, res.fitted_curve, res)
        plot_calibration(ds, axes[:, i])
        axes[0, i].set_title(f"{name}: " + axes[0, i].get_title(), fontsize=6.5)
        axes[0, i].legend(fontsize=5.5)
    fig.savefig("calibration_mason.png", dpi=110)
    print("wrote calibration_mason.png")
    fig, axes = plt.subplots(1, 4, figsize=(12, 3.0), constrained_layout=True)
    phi = [float(s.split("_")[1]) for s in samples]
    for ax, key in zip(axes[:3], cal.NAMES, strict=True):
        ax.errorbar(phi, [full[s].values[key] for s in samples],
                    [full[s].errors[key] for s in samples], fmt="o", capsize=3)
        ax.axhline(cal.PAPER_PARAMETERS[key], color="0.5", ls=":", label="paper")
        ax.set_xlabel("volume fraction")
        ax.set_ylabel(key)
        ax.legend(fontsize="x-small")
    ax = axes[3]
    ax.errorbar(phi, [full[s].scales.stress_scale for s in samples],
                [full[s].scales.stress_scale_err for s in samples], fmt="o", capsize=3,
                label="S [Pa]")
    ax.errorbar(phi, [1e3 * full[s].scales.time_scale for s in samples],
                [1e3 * full[s].scales.time_scale_err for s in samples], fmt="s", capsize=3,
                label="T [ms]")
    ax.set_yscale("log")
    ax.set_xlabel("volume fraction")
    ax.legend(fontsize="x-small")
    fig.savefig("calibration_parameters.png", dpi=110)
    print("wrote calibration_parameters.png")


if __name__ == "__main__":
    main()
