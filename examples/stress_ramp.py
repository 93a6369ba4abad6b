"""A stress ramp (the protocol ``stress_ramp``): the imposed shear stress rises at a constant
rate; the strain follows the elastic line gamma = Sigma / mu until blocks yield, then runs
away past the yield stress (docs/protocols.md).

    python examples/stress_ramp.py              # 32 x 32, three ramp rates, ~ a minute
    python examples/stress_ramp.py --quick      # seconds (used by the tests)
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import epmflow  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny runs")
    args = ap.parse_args()
    n, rates, top = 32, [1e-4, 1e-3, 1e-2], 1.0
    if args.quick:
        n, rates, top = 12, [1e-2], 0.8
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(9.0, 3.6), constrained_layout=True)
    for k, rate in enumerate(rates):
        t_end = top / rate
        cfg = epmflow.default_config().replace(
            lattice={"lx": n, "ly": n},
            loading={"protocol": "stress_ramp", "stress_rate": rate},
            run={"t_end": t_end, "record_interval": t_end / 200, "snapshots": False,
                 "progress": False})
        ds = epmflow.simulate(cfg)
        stress = rate * ds["time"].values  # the imposed stress at the end of each sample
        strain = ds["strain"].values  # (also at the end of each sample)
        elastic = stress / cfg.material.mu
        # the stress at which the strain first leaves the elastic line by 5 %
        off = np.flatnonzero(strain > 1.05 * elastic + 1e-9)
        leave = float(stress[off[0]]) if off.size else float("nan")
        print(f"stress rate {rate:g}: strain leaves gamma = Sigma/mu at Sigma = {leave:.3f}; "
              f"at Sigma = {stress[-1]:.2f} the strain is {strain[-1]:.3g} "
              f"({strain[-1] / elastic[-1]:.3g} x Sigma/mu)")
        ax.plot(stress, strain, color=f"C{k}", label=rf"$\dot\Sigma$ = {rate:g}")
        bx.plot(stress, ds["mean_elastic_energy"].values, color=f"C{k}")
    s = np.linspace(0, top, 50)
    ax.plot(s, s / cfg.material.mu, "k:", lw=1, label=r"$\gamma = \Sigma/\mu$")
    bx.plot(s, s ** 2 / (2 * cfg.material.mu), "k:", lw=1, label=r"$\Sigma^2/2\mu$")
    ax.set_yscale("log")
    ax.set_ylim(1e-2, None)
    ax.set_xlabel(r"imposed stress $\Sigma$ [$\sigma_y$]")
    ax.set_ylabel(r"strain $\gamma$")
    ax.legend(fontsize="small")
    bx.set_xlabel(r"imposed stress $\Sigma$ [$\sigma_y$]")
    bx.set_ylabel(r"mean elastic energy [$\sigma_y^2/\mu$]")
    bx.legend(fontsize="small")
    out = "stress_ramp.png"
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
