"""The paper's channel figures as documented results: bulk predictions (Fig. 9), fluidity
profiles and the cooperativity length (Fig. 10), the Babel number (Fig. 11), fluctuations,
plastic fraction and fluidity (Figs. 12-15), the local flow curve (Fig. 16), Q(grad_p)
(docs/cooperativity.md).

    python examples/channel_cooperativity.py --workers 2     # 29 channel runs, ~7 minutes
    python examples/channel_cooperativity.py --quick         # seconds (used by the tests)

Runs are saved in ``--dir`` (default ``cooperativity-runs``) and reused when present, so the
analysis can be rerun alone.
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import epmflow  # noqa: E402
from epmflow.analysis import cooperativity as coop  # noqa: E402
from epmflow.analysis.flowcurve import batch_sem, run_flow_curve  # noqa: E402
from epmflow.io import open_dataset, write_dataset  # noqa: E402
from epmflow.paper.cases import PAPER_CHANNELS  # noqa: E402
from epmflow.plotting import cooperativity as cplot  # noqa: E402
from epmflow.sweep import local_client, run_points  # noqa: E402

FULL = {w: list(s) for w, s in PAPER_CHANNELS.items()}  # width -> the paper's wall stresses
QUICK = {6: [0.48, 0.72], 12: [0.36, 0.72]}


def runs(args, table, cl):
    """The channel runs and the bulk flow curve, from ``args.dir`` or computed."""
    folder = Path(args.dir)
    folder.mkdir(parents=True, exist_ok=True)
    lx, t_end, transient = (128, 3000.0, 300.0) if not args.quick else (32, 300.0, 50.0)
    base = epmflow.default_config("channel").replace(
        lattice={"lx": lx}, run={"t_end": t_end, "record_interval": 1.0},
        channel={"transient": transient})
    todo, out = [], {}
    for width, stresses in table.items():
        for s in stresses:
            path = folder / f"channel-w{width}-s{s:.2f}.nc"
            if path.exists():
                out[(width, s)] = open_dataset(path)
            else:
                todo.append((width, s, path))
    if todo:
        done = run_points(base, [{"lattice": {"ly": w}, "loading": {"wall_stress": s}}
                                 for w, s, _ in todo], 1, client=cl, desc="channels",
                          folder=folder / "runs")  # (resumes after a kill)
        for (w, s, path), ds in zip(todo, done, strict=True):
            write_dataset(ds, path)
            out[(w, s)] = ds
    curves = {}
    for name, conv in (("flowcurve", "auto"), ("flowcurve-convection", True)):
        fc_path = folder / f"{name}.nc"
        if fc_path.exists():
            curves[conv] = open_dataset(fc_path)
            continue
        n, seeds = (32, 4) if not args.quick else (12, 1)
        fc_cfg = epmflow.default_config().replace(lattice={"lx": n, "ly": n},
                                                  convection={"enabled": conv})
        if args.quick:
            fc_cfg = fc_cfg.replace(flowcurve={"strain_total": 2.0, "strain_transient": 0.5,
                                               "min_duration": 20.0})
        # the paper's rates and 3/tau: the wall rows at sigma_w = 1.52 shear at 1.3/tau, above
        # the stress of the rate-1 point, where the inverse would otherwise extrapolate
        rates = (list(fc_cfg.flowcurve.rates) + [3.0] if not args.quick
                 else [1e-3, 1e-2, 0.1, 1.0])
        curves[conv] = run_flow_curve(fc_cfg, rates=rates, seeds=seeds, client=cl,
                                      progress=False, folder=folder / f"{name}-runs")
        write_dataset(curves[conv], fc_path)
    return out, curves["auto"], curves[True]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny runs")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--dir", default="cooperativity-runs")
    args = ap.parse_args()
    table = QUICK if args.quick else FULL
    client = local_client(args.workers) if args.workers > 1 else contextlib.nullcontext()
    with client as cl:
        chans, fc, fc_conv = runs(args, table, cl)
    analyse(chans, fc, fc_conv, table, quick=args.quick)


def flow_rate(ds):
    """Mean flow rate after the transient and its batch-means error."""
    q = ds["flow_rate"].sel(time=slice(ds.attrs["profile_start_time"], None)).values
    return batch_sem(q)


def general(chans, sd, table, quick=False):
    """Figs. 6-8, 12 and 13: velocity profiles, yield angles, intermittency, fluctuations."""
    w6 = 16 if not quick else 12
    print(f"# Fig. 6: width {w6}, v_max and the measured plug (rows with |sigma| <= sigma_d)")
    for s in [s for s in table[w6] if s <= 0.72]:
        d = chans[(w6, s)]
        v = np.abs(d.velocity_mean.values)
        plug = np.abs(d.line_stress_xy.values) <= sd
        shear = 1.0 - v[plug].min() / v.max() if plug.any() else np.nan
        print(f"{s:7.2f}: v_max {v.max():.5f}, {plug.sum():2d} plug rows, velocity spread in "
              f"the plug (1 - v_min/v_max) {shear:.4f}")
    d7 = chans.get((12, 0.60))
    if d7 is not None:
        plug = np.abs(d7.line_stress_xy.values) <= sd
        th, sdv = d7.yield_angle_mean.values, d7.yield_angle_std.values
        print(f"# Fig. 7: width 12, sigma_w 0.60: yield angle mean / circular std (degree), "
              f"plug rows {np.flatnonzero(plug).tolist()}")
        for j in range(th.size):
            print(f"    row {j:2d}: {th[j]:+7.2f} +- {sdv[j]:6.2f} ({int(d7.yield_count[j])} "
                  f"events){' plug' if plug[j] else ''}")
    print("# Fig. 8: std / mean of the largest streamline speed over time")
    for w in (6, 24) if not quick else (6,):
        for s in (0.48, 0.72):
            if (w, s) in chans:
                d = chans[(w, s)]
                m = d.max_velocity.sel(time=slice(d.attrs["profile_start_time"], None)).values
                print(f"    width {w:2d}, sigma_w {s:.2f}: {m.std() / m.mean():.3f}")
    print(f"# Fig. 12: width {w6}, shear-rate fluctuation at the wall row / the centre row")
    for s in [s for s in table[w6] if s <= 0.72]:
        g = chans[(w6, s)].shear_rate_fluctuation.values
        print(f"{s:7.2f}: wall {g[0]:.4f} / {g[-1]:.4f}, centre {g[g.size // 2]:.4f}, "
              f"min {g.min():.4f}")
    print("# Fig. 13: sigma_w 0.48, plug (minimum) shear-rate fluctuation vs width")
    for w in sorted(table):
        if (w, 0.48) in chans:
            g = chans[(w, 0.48)].shear_rate_fluctuation.values
            print(f"    width {w:2d}: min {g.min():.4f}, wall {g[0]:.4f}")


def analyse(chans, fc, fc_conv, table, quick=False):
    """``fc``: the bulk flow curve without convection (the paper's fit); ``fc_conv``: with
    convection, the dynamics of the channel runs."""
    sd = coop.bulk_plateau(fc)
    print(f"# bulk flow curve: plateau sigma_d = {sd:.4f} (lowest rate "
          f"{float(fc.shear_rate[0]):g}); HB sigma_d = {fc.attrs.get('hb_sigma_d', np.nan):.4f};"
          f" with convection: plateau {coop.bulk_plateau(fc_conv):.4f}")
    general(chans, sd, table, quick)
    # Fig. 9 and Q: bulk predictions of the velocity and the flow rate
    w9 = 16 if not quick else 12
    print(f"# Fig. 9: width {w9}, measured vs bulk-predicted (interpolated flow curve)")
    print(f"{'sigma_w':>7} {'Q measured':>18} {'Q bulk':>22} {'ratio':>6} {'Q bulk conv':>11} "
          f"{'ratio':>6} {'centre |v|':>10} {'bulk':>7} {'conv':>7} {'plug half-width':>15}")
    for s in table[w9]:
        d = chans[(w9, s)]
        p = coop.bulk_prediction(d, fc)
        pc = coop.bulk_prediction(d, fc_conv)
        q, qe = flow_rate(d)
        qb, qc = float(p.flow_rate_bulk), float(pc.flow_rate_bulk)
        qlo, qhi = sorted((float(p.flow_rate_bulk_lower), float(p.flow_rate_bulk_upper)))
        vc = float(np.abs(d.velocity_mean).max())
        vb = float(np.abs(p.velocity_bulk).max())
        vcc = float(np.abs(pc.velocity_bulk).max())
        print(f"{s:7.2f} {q:9.5f} +- {qe:.5f} {qb:9.5f} [{qlo:.5f}, {qhi:.5f}] "
              f"{q / qb if qb else np.nan:6.3f} {qc:11.5f} {q / qc if qc else np.nan:6.3f} "
              f"{vc:10.5f} {vb:7.5f} {vcc:7.5f} {float(p.plug_half_width):7.2f} / "
              f"{float(pc.plug_half_width):.2f}")
    print(f"# Fig. 9: width {w9}, measured / bulk local shear rate on the wall row and on the "
          f"flowing rows next to the plug (|sigma| < 1.5 sigma_d), and rows in the plug with a "
          f"measured rate where the bulk one is 0")
    for s in table[w9]:
        d = chans[(w9, s)]
        rate = np.abs(d.shear_rate_mean.values)
        bulk = np.abs(coop.bulk_prediction(d, fc).shear_rate_bulk.values)
        stress = np.abs(d.line_stress_xy.values)
        edge = (stress > sd) & (stress < 1.5 * sd) & (bulk > 0)
        ratio = rate[edge] / bulk[edge]
        edge_txt = f"{ratio.min():.3f} .. {ratio.max():.3f}" if edge.any() else "none"
        plug = bulk == 0
        print(f"{s:7.2f}: wall rows {rate[0] / bulk[0]:.3f} / {rate[-1] / bulk[-1]:.3f}, near "
              f"the plug {edge_txt}, plug rows {plug.sum()} with mean rate "
              f"{rate[plug].mean() if plug.any() else 0.0:.2e}")
    w12 = 12
    print(f"# Q(grad_p), width {w12}")
    for s in table[w12]:
        d = chans[(w12, s)]
        p = coop.bulk_prediction(d, fc)
        q, qe = flow_rate(d)
        pc = coop.bulk_prediction(d, fc_conv)
        print(f"{s:7.2f} grad_p {d.attrs['grad_p']:.4f}: Q = {q:.5f} +- {qe:.5f}, bulk "
              f"{float(p.flow_rate_bulk):.5f} (band {float(p.flow_rate_bulk_lower):.5f} .. "
              f"{float(p.flow_rate_bulk_upper):.5f}), bulk with convection "
              f"{float(pc.flow_rate_bulk):.5f} ({float(pc.flow_rate_bulk_lower):.5f} .. "
              f"{float(pc.flow_rate_bulk_upper):.5f})")
    # Fig. 10: fluidity profiles of width 12 and the cooperativity length
    runs12 = [chans[(w12, s)] for s in table[w12]]
    fits = {}
    for form in ("constant", "power"):
        fit, _ = coop.fit_channel_xi0(runs12, fc, form=form)
        fits[form] = fit
        print(f"# Fig. 10 ({form} xi): xi0 = {fit.xi0:.4f} +- {fit.xi0_err:.4f} a, rms "
              f"residual {fit.rms_residual:.3g}, {fit.n_points} points")
        for s, d in zip(table[w12], runs12, strict=True):
            one, _ = coop.fit_channel_xi0([d], fc, form=form)
            print(f"    sigma_w {s:.2f} alone: xi0 = {one.xi0:.4f} +- {one.xi0_err:.4f}")
    # Fig. 11: relative deviation vs Babel number, all widths
    every = [d for d in chans.values()]
    babel = coop.collect_babel(every, fc, fits["constant"].xi0)
    print(f"# Fig. 11: {babel.sizes['point']} rows with |sigma| > sigma_d: Spearman rho = "
          f"{babel.attrs['spearman_rho']:.3f} (p = {babel.attrs['spearman_pvalue']:.2g}), "
          f"log-log slope {babel.attrs['loglog_slope']:.3f} over "
          f"{babel.attrs['loglog_n_points']} points with both positive")
    ba, rd = babel.babel.values, babel.relative_deviation.values
    for lo, hi in ((0, 1e-3), (1e-3, 1e-2), (1e-2, 1e-1), (1e-1, np.inf)):
        sel = (ba >= lo) & (ba < hi)
        if sel.any():
            print(f"    Ba in [{lo:g}, {hi:g}): {sel.sum():3d} rows, mean |df/f| "
                  f"{np.nanmean(np.abs(rd[sel])):.3f}, mean df/f {np.nanmean(rd[sel]):+.3f}, std "
                  f"{np.nanstd(rd[sel]):.3f}")
    # Fig. 14: plastic fraction vs fluidity
    pf = coop.plastic_fraction_vs_fluidity(every)
    print(f"# Fig. 14: plastic fraction / fluidity, median {pf.attrs['median_ratio']:.4f}; "
          f"departs by > 30 % below fluidity {pf.attrs['departure_fluidity']:.3g} "
          f"({pf.attrs['n_departing']} rows)")
    fl, ratio = pf.fluidity.values, pf.ratio.values
    for lo, hi in ((0, 0.01), (0.01, 0.03), (0.03, 0.1), (0.1, 0.3), (0.3, np.inf)):
        sel = (fl > lo) & (fl <= hi) & np.isfinite(ratio)
        if sel.any():
            print(f"    fluidity in ({lo:g}, {hi:g}]: {sel.sum():3d} rows, ratio median "
                  f"{np.median(ratio[sel]):.3f} (range {ratio[sel].min():.3f} .. "
                  f"{ratio[sel].max():.3f})")
    # Fig. 15: fluctuations vs fluidity
    from scipy.stats import spearmanr

    f_all = np.concatenate([d.fluidity.values for d in every])
    g_all = np.concatenate([d.shear_rate_fluctuation.values for d in every])
    ok = np.isfinite(f_all) & np.isfinite(g_all) & (f_all > 0)
    rho = spearmanr(f_all[ok], g_all[ok])[0]
    slope, icpt = np.polyfit(np.log(f_all[ok]), np.log(g_all[ok]), 1)
    scatter = np.std(np.log(g_all[ok]) - (slope * np.log(f_all[ok]) + icpt))
    print(f"# Fig. 15: shear-rate fluctuation vs fluidity over all rows: Spearman rho = "
          f"{rho:.3f}, log-log slope {slope:.3f}, rms scatter about it {scatter:.3f} (in log)")
    # Fig. 16: the local flow curve of the widest channel against the bulk one
    wmax = max(table)
    print(f"# Fig. 16: width {wmax}, |sigma| vs the bulk stress at the local rate, "
          f"rows outside the plug")
    lr, ls = np.log(fc.shear_rate.values), np.log(fc.stress.values)
    for s in table[wmax]:
        d = chans[(wmax, s)]
        rate = np.abs(d.shear_rate_mean.values)
        stress = np.abs(d.line_stress_xy.values)
        flowing = (stress > sd) & (rate > fc.shear_rate.values[0])
        if not flowing.any():
            print(f"{s:7.2f}: no row above the plateau")
            continue
        bulk = np.exp(np.interp(np.log(rate[flowing]), lr, ls))
        dev = stress[flowing] / bulk - 1.0
        print(f"{s:7.2f}: {flowing.sum():2d} rows, stress / bulk stress - 1 from "
              f"{dev.min():+.3f} to {dev.max():+.3f} (mean {dev.mean():+.3f})")
    fig, axes = plt.subplots(2, 3, figsize=(15, 8), constrained_layout=True)
    s9 = 1.0 if (w9, 1.0) in chans else table[w9][-1]  # the largest deviation of Q
    d9 = chans[(w9, s9)]
    cplot.plot_bulk_prediction(d9, coop.bulk_prediction(d9, fc), ax=axes[0, 0])
    axes[0, 0].set_title(f"Fig. 9: width {w9}, sigma_w {s9}", fontsize="small")
    cplot.plot_fluidity_fits(runs12, [fits["constant"], fits["power"]], ax=axes[0, 1])
    axes[0, 1].set_title(f"Fig. 10: width {w12}", fontsize="small")
    cplot.plot_babel(babel, ax=axes[0, 2])
    axes[0, 2].set_title("Fig. 11", fontsize="small")
    cplot.plot_plastic_vs_fluidity(pf, ax=axes[1, 0])
    axes[1, 0].set_title("Fig. 14", fontsize="small")
    cplot.plot_fluctuation_vs_fluidity(every, ax=axes[1, 1])
    axes[1, 1].set_title("Fig. 15", fontsize="small")
    axes[1, 1].get_legend().remove() if axes[1, 1].get_legend() else None
    cplot.plot_local_flow_curve([chans[(wmax, s)] for s in table[wmax]], fc, ax=axes[1, 2])
    axes[1, 2].set_title(f"Fig. 16: width {wmax}", fontsize="small")
    fig.savefig("cooperativity.png", dpi=100)
    print("wrote cooperativity.png")


if __name__ == "__main__":
    main()
