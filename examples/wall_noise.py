"""Fictitious plastic events along the walls (Figs. 17-18) and a reduced-yield-stress layer at
the walls, in a channel of width 24 (docs/wallnoise.md).

    python examples/wall_noise.py                 # 17 channel runs + a flow curve, ~12 min
    python examples/wall_noise.py --quick         # seconds (used by the tests)
    python examples/wall_noise.py --workers 2     # runs of a group in parallel

Runs are saved in ``--dir`` (default ``wallnoise-runs``) and reused when present, so the
analysis can be rerun alone; every number and the figure of docs/wallnoise.md come from here.
Errors: ``+-`` batch-means standard errors of the sampled series (flow rate, plug speed,
velocity differences) or, for time-averaged profiles, half the difference between the two
walls (the two halves of the channel are independent estimates).
"""

from __future__ import annotations

import argparse
import contextlib
import tomllib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import epmflow  # noqa: E402
from epmflow.analysis import cooperativity as coop  # noqa: E402
from epmflow.analysis.flowcurve import batch_sem, run_flow_curve  # noqa: E402
from epmflow.config import Config  # noqa: E402
from epmflow.io import open_dataset, write_dataset  # noqa: E402
from epmflow.plotting import channel as chplot  # noqa: E402
from epmflow.plotting import cooperativity as cplot  # noqa: E402
from epmflow.simulation import Simulation  # noqa: E402
from epmflow.sweep import local_client, run_points  # noqa: E402

PHI, AMPLITUDE, RESHUFFLE = 1 / 3, 4.5, 100.0  # the paper's fraction and intensity


def groups(quick: bool) -> dict:
    """name -> (overrides of the base configuration, nominal wall stresses ``sigma_w =
    grad_p W / 2`` with ``W`` the width between the wall rows' centre lines, and the factor
    by which a run's own wall stress differs: ``interior`` is the channel with walls on the
    lattice edges around the medium of the wall-row channel, width ``W - 1`` at the same
    ``grad_p``)."""
    fig17 = [0.36, 0.48, 0.8, 1.0, 1.1] if not quick else [0.48, 1.0]
    pair = [0.48, 1.0] if not quick else [1.0]  # (--quick: the flowing one of the pair)
    w = 24 if not quick else 12
    centre = {"lattice": {"ly": w + 1}, "channel": {"walls": "centre"}}
    noise = {"noise_fraction": PHI, "noise_amplitude": AMPLITUDE}
    layer = [0.5] + [1.0] * (w - 2) + [0.5]
    return {
        "centre": (centre, fig17, 1.0),  # A = 0: the plain channel with wall rows
        "noise": ({**centre, "channel": {"walls": "centre", **noise}}, fig17, 1.0),
        "reshuffled": ({**centre, "channel": {"walls": "centre", **noise,
                                              "noise_reshuffle_interval": RESHUFFLE}}, pair,
                       1.0),
        "strain-convention": ({**centre, "channel": {"walls": "centre", **noise,
                                                     "noise_amplitude": 2 * AMPLITUDE}},
                              pair[:1], 1.0),
        "boundary": ({"lattice": {"ly": w}}, pair, 1.0),  # walls on the lattice edges
        "interior": ({"lattice": {"ly": w - 1}}, pair, (w - 1) / w),
        "layer": ({"lattice": {"ly": w}, "material": {"rows": {
            "sigma_y": layer, "sigma_uy": [0.17 * v for v in layer]}}}, pair, 1.0),
    }


def runs(args, cl):
    """The channel runs by (group, wall stress), and the bulk flow curve."""
    folder = Path(args.dir)
    folder.mkdir(parents=True, exist_ok=True)
    lx, t_end, transient = (128, 3000.0, 300.0) if not args.quick else (32, 200.0, 40.0)
    base = epmflow.default_config("channel").replace(
        lattice={"lx": lx}, run={"t_end": t_end, "record_interval": 1.0},
        channel={"transient": transient})
    out = {}
    for name, (over, stresses, factor) in groups(args.quick).items():
        cfg = base.replace(**over)
        todo = []
        for s in stresses:
            path = folder / f"{name}-s{s:.2f}.nc"
            if path.exists():
                out[(name, s)] = open_dataset(path)
            else:
                todo.append((s, path))
        if todo:
            done = run_points(cfg, [{"loading": {"wall_stress": s * factor}}
                                    for s, _ in todo], 1,
                              client=cl, desc=name, folder=folder / f"{name}-runs")
            for (s, path), ds in zip(todo, done, strict=True):
                write_dataset(ds, path)
                out[(name, s)] = ds
    fc_path = folder / "flowcurve.nc"
    if fc_path.exists():
        fc = open_dataset(fc_path)
    else:
        n, seeds = (32, 4) if not args.quick else (12, 1)
        fc_cfg = epmflow.default_config().replace(lattice={"lx": n, "ly": n})
        rates = list(fc_cfg.flowcurve.rates) + [3.0]
        if args.quick:
            fc_cfg = fc_cfg.replace(flowcurve={"strain_total": 2.0, "strain_transient": 0.5,
                                               "min_duration": 20.0})
            rates = [1e-3, 1e-2, 0.1, 1.0, 3.0]
        fc = run_flow_curve(fc_cfg, rates=rates, seeds=seeds, client=cl, progress=False,
                            folder=folder / "flowcurve-runs")
        write_dataset(fc, fc_path)
    return out, fc


def two_walls(lower: float, upper: float) -> tuple[float, float]:
    """Mean of a lower- and an upper-wall estimate and its error (half their difference)."""
    return 0.5 * (lower + upper), 0.5 * abs(lower - upper)


def material_rows(d) -> tuple[int, int]:
    """The first and the last row of the medium (the wall rows of centre walls excluded)."""
    return (1, d.sizes["y"] - 2) if d.attrs["walls"] == "centre" else (0, d.sizes["y"] - 1)


def after(d, name):
    return d[name].sel(time=slice(d.attrs["profile_start_time"], None)).values


def flow_stats(d) -> dict:
    """Flow rate, plug speed (largest streamline speed), the velocity gained across the
    medium's rows past the first two on each side (v_max - |v| of the 3rd row), all with
    batch-means errors of their sampled series."""
    v = np.abs(after(d, "velocity"))
    lo, hi = material_rows(d)
    inner = v.max(axis=1) - 0.5 * (v[:, lo + 2] + v[:, hi - 2])
    return {"Q": batch_sem(np.abs(after(d, "flow_rate"))),
            "vmax": batch_sem(np.abs(after(d, "max_velocity"))),
            "inner": batch_sem(inner)}


def near_wall(d, fc, offset: int = 0) -> dict:
    """At the ``offset``-th row of the medium from each wall: the local shear rate over the
    bulk rate at its stress (Figs. 16-17), the shear-rate fluctuation, and the fluctuation
    over that two rows further in (above 1: the profile still rises toward the wall, Fig. 18);
    each the mean of the two walls with its error."""
    lo, hi = material_rows(d)
    rate = np.abs(d.shear_rate_mean.values)
    stress = np.abs(d.line_stress_xy.values)
    bulk = coop.bulk_shear_rate(fc, stress)
    g = d.shear_rate_fluctuation.values
    a, b = lo + offset, hi - offset
    return {"ratio": two_walls(rate[a] / bulk[a], rate[b] / bulk[b]),
            "stress": two_walls(stress[a], stress[b]),
            "g": two_walls(g[a], g[b]),
            "rise": two_walls(g[a] / g[a + 2], g[b] / g[b - 2])}


def fmt(pair, digits=4) -> str:
    m, e = pair
    return f"{m:.{digits}f} +- {e:.{digits}f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny runs")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--dir", default="wallnoise-runs")
    ap.add_argument("--figure", default="wallnoise.png")
    args = ap.parse_args()
    client = local_client(args.workers) if args.workers > 1 else contextlib.nullcontext()
    with client as cl:
        chans, fc = runs(args, cl)
    analyse(chans, fc, groups(args.quick), args.figure)


def analyse(chans, fc, table, figure):
    sd = coop.bulk_plateau(fc)
    print(f"# bulk flow curve: plateau sigma_d = {sd:.4f}; channel width "
          f"{chans[('boundary', table['boundary'][1][0])].sizes['y']}")
    print("# A = 0: the wall-row channel (no-slip on the wall rows' centre lines, width W) "
          "against walls on the lattice edges: width W (the same no-slip planes), and width "
          "W - 1 at the same grad_p (the same medium and stress profile, without the wall "
          "rows' elastic half blocks)")
    for s in table["boundary"][1]:
        fcn = flow_stats(chans[("centre", s)])
        for other in ("boundary", "interior"):
            fb = flow_stats(chans[(other, s)])
            for key, label in (("Q", "flow rate"), ("vmax", "plug speed")):
                (a, ea), (b, eb) = fb[key], fcn[key]
                print(f"  sigma_w {s:.2f} {label:10s}: {other:8s} {a:.5f} +- {ea:.5f}, wall "
                      f"rows {b:.5f} +- {eb:.5f}, difference {(b - a) / np.hypot(ea, eb):+.1f} "
                      "sigma")
    print("# Figs. 16-17: local shear rate / bulk rate at the local stress, first row of the "
          "medium (and the third), without and with noise "
          f"(phi = {PHI:.3f}, plastic stress rate {AMPLITUDE})")
    for s in table["noise"][1]:
        parts = []
        for name in ("centre", "noise"):
            d = chans[(name, s)]
            n0, n2 = near_wall(d, fc, 0), near_wall(d, fc, 2)
            parts.append(f"{name}: {fmt(n0['ratio'], 3)} (3rd row {fmt(n2['ratio'], 3)})")
        first = near_wall(chans[("noise", s)], fc)["stress"][0]
        print(f"  sigma_w {s:.2f} (first row: |sigma| {first:.3f}): " + "; ".join(parts))
    print("# Fig. 18: shear-rate fluctuation at the first row of the medium, and its ratio to "
          "the third row's (> 1: still rising toward the wall; without noise it flattens)")
    for s in table["noise"][1]:
        parts = []
        for name in ("centre", "noise"):
            n0 = near_wall(chans[(name, s)], fc, 0)
            parts.append(f"{name}: {fmt(n0['g'])} (ratio {fmt(n0['rise'], 3)})")
        print(f"  sigma_w {s:.2f}: " + "; ".join(parts))
    print(f"# reshuffling the sources every {RESHUFFLE:g} tau, and the strain-rate convention "
          f"(plastic stress rate {2 * AMPLITUDE:g} = 2 mu x {AMPLITUDE})")
    for name in ("noise", "reshuffled", "strain-convention"):
        for s in table[name][1]:
            d = chans[(name, s)]
            n0 = near_wall(d, fc, 0)
            f = flow_stats(d)
            print(f"  {name:17s} sigma_w {s:.2f}: rate ratio {fmt(n0['ratio'], 3)}, "
                  f"fluctuation {fmt(n0['g'])} (ratio {fmt(n0['rise'], 3)}), flow rate "
                  f"{fmt(f['Q'], 3)}, plug speed {fmt(f['vmax'], 4)}")
    print("# the sources' static response, the same on a block between redraws: its spread "
          "along the first row of the medium (a redraw turns it into time fluctuation there)")
    for s in table["reshuffled"][1]:
        d = chans[("noise", s)]
        sim = Simulation(Config.model_validate(tomllib.loads(d.attrs["config_toml"])))
        r = sim.hook("wallnoise").response[1] / sim.material.mu
        lo, hi = material_rows(d)
        g0 = near_wall(d, fc, 0)["g"][0]
        spread = two_walls(r[lo].std(), r[hi].std())[0]
        print(f"  sigma_w {s:.2f}: std_x of (G * s_fict)_xy / mu {spread:.4f}; "
              f"sqrt(fixed-pattern fluctuation^2 + its square) {np.hypot(g0, spread):.4f}")
    print("# noise: the sources' plastic strain makes the medium slide along the walls "
          "(velocity of the first row of the medium; phi A / (2 mu) per wall row: "
          f"{PHI * AMPLITUDE / 2:.3f})")
    for s in table["noise"][1]:
        for name in ("centre", "noise"):
            d = chans[(name, s)]
            v = np.abs(after(d, "velocity"))
            lo, hi = material_rows(d)
            print(f"  {name:6s} sigma_w {s:.2f}: {fmt(batch_sem(0.5 * (v[:, lo] + v[:, hi])))}")
    print("# reduced yield stress layer (sigma_y, sigma_uy halved on the outermost rows), walls "
          "on the lattice edges: the rest of the channel")
    for s in table["layer"][1]:
        fb, fl = flow_stats(chans[("boundary", s)]), flow_stats(chans[("layer", s)])
        for key, label in (("Q", "flow rate"), ("vmax", "plug speed"),
                           ("inner", "v_max - v(3rd row)")):
            (a, ea), (b, eb) = fb[key], fl[key]
            print(f"  sigma_w {s:.2f} {label:18s}: plain {a:.5f} +- {ea:.5f}, layer "
                  f"{b:.5f} +- {eb:.5f} (ratio {b / a:.3f})")
        nb, nl = near_wall(chans[("boundary", s)], fc, 2), near_wall(chans[("layer", s)], fc, 2)
        print(f"  sigma_w {s:.2f} 3rd row rate / bulk: plain {fmt(nb['ratio'], 3)}, layer "
              f"{fmt(nl['ratio'], 3)}")
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    stresses = table["noise"][1]
    cplot.plot_local_flow_curve([chans[("centre", s)] for s in stresses], fc, ax=axes[0, 0])
    axes[0, 0].set_title("Fig. 16: wall rows, no noise", fontsize="small")
    cplot.plot_local_flow_curve([chans[("noise", s)] for s in stresses], fc, ax=axes[0, 1])
    axes[0, 1].set_title(f"Fig. 17: noise on {PHI:.2f} of the wall blocks, "
                         f"s_xy = +-{AMPLITUDE}", fontsize="small")
    for ax in axes[0]:
        ax.set_xlim(1e-4, 5.0)
        ax.set_ylim(0.1, 1.5)
    chplot.plot_shear_rate_fluctuation([chans[("noise", s)] for s in stresses], ax=axes[1, 0])
    for i, s in enumerate(stresses):
        d = chans[("centre", s)]
        y = d.y.values
        keep = slice(1, -1)
        axes[1, 0].plot(y[keep] - y.mean(), d.shear_rate_fluctuation.values[keep], ":",
                        color=f"C{i}", lw=1)
    axes[1, 0].set_title("Fig. 18: with noise (dotted: without)", fontsize="small")
    chplot.plot_velocity_profile([chans[("boundary", s)] for s in table["layer"][1]]
                                 + [chans[("layer", s)] for s in table["layer"][1]],
                                 ax=axes[1, 1], relative=False)
    axes[1, 1].set_title("reduced yield stress layer: plain (C0, C1) and layer (C2, C3)",
                         fontsize="small")
    fig.savefig(figure, dpi=100)
    print(f"wrote {figure}")


if __name__ == "__main__":
    main()
