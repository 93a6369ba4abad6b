"""Flow curve of the paper's parameters and its Herschel-Bulkley fit (paper Fig. 5).

    python examples/flow_curve.py            # 32 x 32, rates 1e-4 ... 1, about 2 minutes
    python examples/flow_curve.py --quick    # a few seconds (used by the tests)
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")

import epmflow  # noqa: E402
from epmflow.analysis.flowcurve import fit_herschel_bulkley, run_flow_curve  # noqa: E402
from epmflow.plotting import plot_flow_curve  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny runs")
    ap.add_argument("--seeds", type=int, default=1)
    args = ap.parse_args()
    cfg = epmflow.default_config().replace(lattice={"lx": 32, "ly": 32})
    rates = [1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0]
    if args.quick:
        cfg = cfg.replace(lattice={"lx": 12, "ly": 12},
                          flowcurve={"strain_total": 2.0, "strain_transient": 0.5,
                                     "min_duration": 20.0})
        rates = [0.03, 0.1, 0.3, 1.0]
    ds = run_flow_curve(cfg, rates=rates, seeds=args.seeds, progress=False)
    for r, s, e in zip(ds.shear_rate.values, ds.stress.values, ds.stress_sem.values,
                       strict=True):
        print(f"{r:8.1e} {s:.5f} +- {e:.5f}")
    for lo, hi in ((None, None), (1e-4, 0.1), (1e-3, 1.0)):
        try:
            print(fit_herschel_bulkley(ds.shear_rate, ds.stress, lo, hi).summary())
        except ValueError as err:
            print(f"window {lo}..{hi}: {err}")
    ax = plot_flow_curve(ds)
    ax.figure.savefig("flow_curve.png", dpi=110)
    print("wrote flow_curve.png")


if __name__ == "__main__":
    main()
