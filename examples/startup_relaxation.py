"""Start-up shear and relaxation after cessation at the paper's parameters (docs/protocols.md).

1. Start-up from a stress-free state: the stress overshoot vs the rate, and the steady
   stress against flow-curve runs at the same rates.
2. A flowing state (shear rate 1e-2, strain 4) is checkpointed; start-up runs from it after
   a rest of t_w at zero rate: the overshoot vs t_w (t_w = 0, a run that continues the flow,
   is the noise floor of the measure) and vs the start-up rate after t_w = 100.
3. Relaxation: shear from rest to strain 4, then rate 0: the residual stress and its decay vs
   the pre-shear rate.

    python examples/startup_relaxation.py              # 64 x 64, 4 seeds, ~10 minutes
    python examples/startup_relaxation.py --quick      # seconds (used by the tests)
    python examples/startup_relaxation.py --lattice 32 --refine 1 --startup-only
                                                       # docs/protocols.md's start-up tables
"""

from __future__ import annotations

import argparse
import contextlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import epmflow  # noqa: E402
from epmflow.analysis.flowcurve import run_flow_curve  # noqa: E402
from epmflow.analysis.transients import overshoot_summary, residual_summary  # noqa: E402
from epmflow.plotting.protocols import plot_relaxation, plot_startup  # noqa: E402
from epmflow.sweep import local_client, run_points  # noqa: E402


def table(ds, dim, names):
    for i in range(ds.sizes[dim]):
        p = ds.isel({dim: i})
        cells = [f"{float(p[dim]):8.3g}"]
        for n in names:
            cells.append(f"{float(p[n]):.4f} +- {float(p[n + '_sem']):.4f}")
        print("  ".join(cells))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny runs")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--lattice", type=int, default=64, help="lattice edge in blocks")
    ap.add_argument("--refine", type=int, default=2, help="subblocks per block edge")
    ap.add_argument("--startup-only", action="store_true",
                    help="the start-up tables and panels only (no relaxation, no flow curve)")
    args = ap.parse_args()
    n, seeds, strain = args.lattice, args.seeds, 3.0
    waits = [0.0, 1.0, 10.0, 100.0, 1000.0]
    rates = [1e-3, 3e-3, 1e-2, 3e-2, 0.1]
    pre_rates = [1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3]
    relax_time = 2000.0
    if args.quick:
        n, seeds, strain = 12, 2, 2.5
        waits, rates, pre_rates, relax_time = [0.0, 100.0], [1e-2, 0.1], [1e-2, 0.1], 200.0
    if args.startup_only:
        pre_rates = []
    cfg = epmflow.default_config().replace(lattice={"lx": n, "ly": n, "refine": args.refine},
                                           run={"progress": False, "snapshots": False})
    flowing = cfg.replace(loading={"shear_rate": 1e-2}, run={"t_end": 400.0})
    epmflow.simulate(flowing, checkpoint="flowing.ckpt.nc")
    start = cfg.replace(loading={"protocol": "startup"},
                        startup={"initial_state": "flowing.ckpt.nc", "sample_strain": 0.005})
    client = local_client(args.workers) if args.workers > 1 else contextlib.nullcontext()
    with client as cl:
        fresh = run_points(cfg.replace(loading={"protocol": "startup"}),
                           [{"loading": {"shear_rate": r}, "run": {"t_end": strain / r}}
                            for r in rates], seeds, client=cl, desc="stress-free")
        by_wait = run_points(start.replace(loading={"shear_rate": 1e-2}),
                             [{"startup": {"waiting_time": w},
                               "run": {"t_end": w + strain / 1e-2}} for w in waits],
                             seeds, client=cl, desc="waiting times")
        by_rate = run_points(start.replace(startup={"waiting_time": 100.0}),
                             [{"loading": {"shear_rate": r},
                               "run": {"t_end": 100.0 + strain / r}} for r in rates],
                             seeds, client=cl, desc="rates")
        relax = run_points(cfg.replace(loading={"protocol": "relaxation"},
                                       relaxation={"preshear_strain": 4.0}),
                           [{"loading": {"shear_rate": r},
                             "run": {"t_end": 4.0 / r + relax_time}} for r in pre_rates],
                           seeds, client=cl, desc="relaxation") if pre_rates else []
        fc = run_flow_curve(cfg.replace(flowcurve={"strain_total": 6.0,
                                                   "strain_transient": 2.0}),
                            rates=rates, seeds=1, client=cl, progress=False)
    steady = strain - 1.0
    names = ["peak_stress", "peak_strain", "overshoot", "noise_overshoot", "steady_stress"]
    print(f"# start-up from a stress-free state vs rate ({n} x {n}, {seeds} seeds)")
    print("    rate  " + "  ".join(f"{x:>18}" for x in names))
    table(overshoot_summary(fresh, by="shear_rate", steady_strain=steady), "shear_rate", names)
    print(f"# start-up at 1e-2 from the flowing state after a rest t_w ({n} x {n}, {seeds} seeds)")
    print("     t_w  " + "  ".join(f"{x:>18}" for x in names))
    table(overshoot_summary(by_wait, by="waiting_time", steady_strain=steady), "waiting_time",
          names)
    print("# start-up after t_w = 100 vs rate; flow curve (strain 6, one seed) beside")
    ov = overshoot_summary(by_rate, by="shear_rate", steady_strain=steady)
    table(ov, "shear_rate", names)
    for r, s, e in zip(fc.shear_rate.values, fc.stress.values, fc.stress_sem.values,
                       strict=True):
        print(f"flow curve {r:8.3g} {s:.4f} +- {e:.4f}")
    if relax:
        print("# relaxation after shear to strain 4 vs the pre-shear rate")
        res = residual_summary(relax)
        names_r = ["stress_before", "residual_stress", "half_time"]
        print(" pre-rate " + "  ".join(f"{x:>18}" for x in names_r))
        table(res, "shear_rate", names_r)
    panels = 4 if relax else 3
    fig, axes = plt.subplots(1, panels, figsize=(4.3 * panels, 3.8), constrained_layout=True)
    plot_startup(fresh[::seeds], ax=axes[0], label_by="shear_rate")
    axes[0].set_title("from a stress-free state", fontsize="small")
    plot_startup(by_wait[::seeds], ax=axes[1], label_by="waiting_time")
    axes[1].set_title("rate 1e-2, from flow after a rest t_w", fontsize="small")
    plot_startup(by_rate[::seeds], ax=axes[2], label_by="shear_rate")
    axes[2].set_title("from flow after a rest of 100 tau", fontsize="small")
    name = "startup_relaxation.png"
    if relax:
        plot_relaxation(relax[::seeds], ax=axes[3])
    else:
        name = "startup.png"
    fig.savefig(name, dpi=110)
    print(f"wrote {name}")


if __name__ == "__main__":
    main()
