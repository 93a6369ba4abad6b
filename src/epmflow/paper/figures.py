"""The paper's figures: a registry ``{"fig05": PaperFigure}`` of builders and the verdicts.

Each builder takes the :class:`~epmflow.paper.cases.PaperRuns` and returns a
:class:`FigureResult`: the matplotlib figure, the Dataset(s) drawn in it, and
:class:`Verdict` rows comparing a number (or a stated behaviour) of the paper with this
package's, computed from the runs. The paper's numbers are quoted with their source (a
caption or a section); ours are never typed in.

Tolerance rule (:func:`compare`): a value agrees when ``|ours - paper| <= tol + 2 err``, where
``err`` is our standard error and ``tol`` the precision of the paper's statement: 15 % of the
value for "around X" or "X approximately", half a unit of the last digit for a plain number.
"agrees" and "differs" are given only to quantities defined the same way in the paper and
here: a number that depends on the discretisation is shown for every kernel and refinement
and is "depends on the discretisation" when those cases straddle the paper's value
(:func:`discretisation`); a number in a unit the paper does not state is "not comparable" and
a quantity free of that unit (a ratio) is compared instead. A stated behaviour (a plug, an
ordering, a trend) is checked by a criterion written in the row's rule, one the runs could
fail; where it is a number on one side of a bound (:func:`bound`) it carries its error (batch
means, or a bootstrap over runs or rows, :func:`bootstrap`) and is "not resolved" when it lies
within two errors of the bound. A comparison with experimental data not shipped here is "not
comparable".
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

__all__ = ["Verdict", "FigureResult", "PaperFigure", "FIGURES", "VERDICTS", "register",
           "compare", "check", "bound", "bootstrap", "discretisation", "not_comparable"]

AGREES, DIFFERS, NOT_COMPARABLE = "agrees", "differs", "not comparable"
DEPENDS = "depends on the discretisation"
UNRESOLVED = "not resolved"
#: every verdict, in the order the report counts them
VERDICTS = (AGREES, DIFFERS, DEPENDS, UNRESOLVED, NOT_COMPARABLE)


@dataclass(frozen=True)
class Verdict:
    """One row of the report: a quantity, the paper's value and its source, ours, and the
    verdict (``agrees``, ``differs`` or ``not comparable``) with its reason or rule."""

    quantity: str
    paper: str
    source: str
    ours: str
    verdict: str
    reason: str = ""

    def line(self) -> str:
        """The one-line verdict: "agrees", "differs: by ... (reason)", ..."""
        return self.verdict + (f": {self.reason}" if self.reason else "")


def _fmt(x: float, err: float | None = None) -> str:
    if x is None or not np.isfinite(x):
        return "n/a"
    text = f"{x:.4g}"
    if err is not None and np.isfinite(err) and err > 0:
        text += f" ± {err:.2g}"
    return text


def compare(quantity: str, paper: float, source: str, ours: float, err: float = 0.0,
            tol: float = 0.0, why: str = "", paper_text: str | None = None) -> Verdict:
    """Compare a number of ours with the paper's by the module's tolerance rule.

    ``why``: the known reason for a difference (added to a "differs" verdict)."""
    paper_text = paper_text or f"{paper:g}"
    if ours is None or not np.isfinite(ours):
        return Verdict(quantity, paper_text, source, "n/a", NOT_COMPARABLE,
                       "no value from these runs")
    e = err if err is not None and np.isfinite(err) else 0.0
    diff = ours - paper
    if abs(diff) <= tol + 2.0 * e:
        return Verdict(quantity, paper_text, source, _fmt(ours, err), AGREES,
                       f"within {tol:.3g} + 2 standard errors")
    rel = f", x{ours / paper:.3g}" if paper != 0 else ""
    reason = f"by {diff:+.3g}{rel}" + (f"; {why}" if why else "")
    return Verdict(quantity, paper_text, source, _fmt(ours, err), DIFFERS, reason)


def check(quantity: str, paper: str, source: str, ours: str, ok: bool, rule: str,
          why: str = "") -> Verdict:
    """A stated behaviour: ``ok`` says whether ours shows it by ``rule``."""
    if ok is None:
        return Verdict(quantity, paper, source, ours, NOT_COMPARABLE, rule)
    reason = "criterion: " + rule.removeprefix("agrees when ") + (
        "" if ok or not why else f"; {why}")
    return Verdict(quantity, paper, source, ours, AGREES if ok else DIFFERS, reason)


def bound(quantity: str, paper: str, source: str, value: float, err: float, limit: float,
          above: bool, rule: str, ours: str | None = None) -> Verdict:
    """A stated behaviour read as a number on one side of ``limit``: "agrees" when ``value``
    is beyond it by more than two errors on the stated side (``above``: ``value - 2 err >
    limit``), "differs" when beyond it by two errors on the other, else "not resolved"
    (the runs cannot tell). ``err`` NaN counts as 0."""
    ours = ours or _fmt(value, err)
    if value is None or not np.isfinite(value):
        return Verdict(quantity, paper, source, ours, NOT_COMPARABLE, "no value from these runs")
    e = err if err is not None and np.isfinite(err) else 0.0
    side = (value - limit) if above else (limit - value)
    rule = (f"criterion: {rule}; agrees when {'above' if above else 'below'} {limit:g} by "
            "more than 2 errors, differs when beyond it on the other side by as much")
    if side > 2 * e:
        return Verdict(quantity, paper, source, ours, AGREES, rule)
    if side < -2 * e:
        return Verdict(quantity, paper, source, ours, DIFFERS, rule)
    return Verdict(quantity, paper, source, ours, UNRESOLVED,
                   rule + f"; {value:.3g} is within 2 errors ({e:.2g}) of {limit:g}")


def bootstrap(stat: Callable, groups: list, n: int = 400, seed: int = 0) -> float:
    """Standard error of ``stat(sample)`` over ``n`` resamples (with replacement) of
    ``groups`` (runs or rows; a fixed seed, so the report is reproducible). NaN when fewer
    than three groups or finite resamples."""
    if len(groups) < 3:
        return float("nan")
    rng = np.random.default_rng(seed)
    vals = []
    for _ in range(n):
        pick = rng.integers(0, len(groups), len(groups))
        x = stat([groups[i] for i in pick])
        if x is not None and np.isfinite(x):
            vals.append(float(x))
    return float(np.std(vals, ddof=1)) if len(vals) >= 3 else float("nan")


def discretisation(quantity: str, paper: float, source: str, values: dict[str, float],
                   tol: float, why: str, paper_text: str | None = None) -> Verdict:
    """A number of the discretisation, ``values`` (case -> value) for every kernel and
    refinement: "agrees" / "differs" when every case does, else "depends on the
    discretisation" (the paper's value lies between cases that agree and cases that do not,
    or between cases on either side of it)."""
    paper_text = paper_text or f"{paper:g}"
    finite = {k: x for k, x in values.items() if np.isfinite(x)}
    ours = ", ".join(f"{k}: {x:.3g}" for k, x in finite.items()) or "n/a"
    if not finite:
        return Verdict(quantity, paper_text, source, ours, NOT_COMPARABLE,
                       "no value from these runs")
    close = [abs(x - paper) <= tol for x in finite.values()]
    if all(close):
        return Verdict(quantity, paper_text, source, ours, AGREES,
                       f"every discretisation within {tol:g}")
    lo, hi = min(finite.values()), max(finite.values())
    if any(close) or lo < paper < hi:
        return Verdict(quantity, paper_text, source, ours, DEPENDS,
                       f"{sum(close)} of {len(close)} cases within {tol:g}, the range "
                       f"{lo:.3g} to {hi:.3g} spanning the paper's value; {why}")
    return Verdict(quantity, paper_text, source, ours, DIFFERS,
                   f"every discretisation beyond {tol:g}; {why}")


def not_comparable(quantity: str, paper: str, source: str, why: str,
                   ours: str = "n/a") -> Verdict:
    return Verdict(quantity, paper, source, ours, NOT_COMPARABLE, why)


@dataclass
class FigureResult:
    """What a builder returns: the figure, the Datasets behind it (by name), the verdicts."""

    figure: object
    data: dict[str, xr.Dataset] = field(default_factory=dict)
    verdicts: list[Verdict] = field(default_factory=list)
    note: str = ""


@dataclass(frozen=True)
class PaperFigure:
    """A figure of the paper: its number, a short title, its caption (quoted, LaTeX
    removed) and the builder."""

    key: str
    title: str
    caption: str
    build: Callable


FIGURES: dict[str, PaperFigure] = {}


def register(key: str, title: str, caption: str):
    """Decorator: add a builder to :data:`FIGURES` under ``key`` (``"figNN"``)."""

    def deco(fn):
        FIGURES[key] = PaperFigure(key, title, " ".join(caption.split()), fn)
        return fn

    return deco


# ------------------------------------------------------------------------------- helpers
def _figure(ncols: int = 1, width: float | None = None, height: float = 4.0):
    import matplotlib.pyplot as plt

    width = width or (6.0 if ncols == 1 else 5.4 * ncols)
    fig, axes = plt.subplots(1, ncols, figsize=(width, height), constrained_layout=True)
    return fig, np.atleast_1d(axes)


def _sigma_d(runs) -> float:
    from ..analysis.cooperativity import bulk_plateau

    return float(bulk_plateau(runs.flowcurve))


def _after(ds: xr.Dataset, name: str) -> np.ndarray:
    return ds[name].sel(time=slice(ds.attrs.get("profile_start_time", 0.0), None)).values


def _nearest_width(runs, width: int) -> int:
    return min(runs.widths(), key=lambda w: (abs(w - width), -w))


def _runs_at(runs, width: int, stresses=None) -> list[xr.Dataset]:
    have = runs.stresses(width)
    chosen = [s for s in have if stresses is None or any(abs(s - t) < 1e-9 for t in stresses)]
    return [runs.channel(width, s) for s in (chosen or have)]


def _points(table: dict[str, list]) -> xr.Dataset:
    """A small Dataset along ``point`` from columns ``name: (values, units, long_name)``."""
    return xr.Dataset({k: ("point", np.asarray(v[0], dtype=float),
                           {"units": v[1], "long_name": v[2]}) for k, v in table.items()})


def _stack(chans, names) -> xr.Dataset:
    """The variables ``names`` of runs of one width, stacked along ``wall_stress``."""
    ds = xr.concat([d[list(names)].expand_dims(wall_stress=[float(d.attrs["wall_stress"])])
                    for d in chans], "wall_stress")
    ds.attrs = {"kind": "paper_figure_data"}
    ds["wall_stress"].attrs.update(units="sigma_y", long_name="shear stress at the walls")
    return ds


def _title(ax, text: str) -> None:
    ax.set_title(text, fontsize="small")


# ------------------------------------------------------------------------------- Figs. 1-4
@register("fig01", "Strain field of a single plastic event",
          "Deformation field eps^(1) induced by a single plastic event eps_xy^pl. Top: "
          "eps_xy^(1) component; bottom: eps_xx^(1) component. The values are normalised by "
          "the absolute value of the locally induced deformation eps_xy^(1). Because of the "
          "comparatively large (in magnitude) peak value at the origin, the central block has "
          "been artificially coloured.")
def fig01(runs) -> FigureResult:
    from ..plotting.response import plot_response_map

    ds = runs.responses["periodic"]
    fig, axes = _figure(2, height=4.2)
    plot_response_map(ds, "xy", ax=axes[0])
    plot_response_map(ds, "xx", ax=axes[1])
    row, col = int(ds.attrs["row"]), int(ds.attrs["col"])
    r = max(2, ds.sizes["x"] // 8)
    g = ds["eps_xy"].values
    axis, diag = float(g[row, col + r]), float(g[row + r, col + r])
    ok = bool(np.sign(axis) != np.sign(diag) and axis != 0 and diag != 0)
    v = [check("eps_xy four-fold (quadrupolar) sign pattern: along x vs along the diagonal",
               "opposite signs (the pattern of Fig. 1)", "Fig. 1",
               f"{axis:+.3g} / {diag:+.3g} at distance {r}", ok,
               "agrees when the signs differ")]
    return FigureResult(fig, {"response": ds}, v)


@register("fig03", "Local relaxation vs distance to a wall",
          "Decrease |eps_xy^(1)| of the local elastic strain induced by a given plastic strain "
          "eps_xy^pl as a function of the distance y to the wall (expressed in block units, "
          "which is the only relevant length scale). Values have been normalised to the "
          "'bulk' value, that is, the quantity measured infinitely far from the wall.")
def fig03(runs) -> FigureResult:
    from ..plotting.response import plot_wall_profile
    from .cases import WALL_KERNELS, WALL_REFINES

    fig, axes = _figure(1)
    cases, rows = [], []
    for kernel in WALL_KERNELS:
        for refine in WALL_REFINES:
            ds = runs.responses.get(f"wall_profile_{kernel}_r{refine}")
            if ds is None:
                continue
            plot_wall_profile(ds, ax=axes[0])
            cases.append((kernel, refine))
            rows.append(float(ds["ratio"].values[0]) - 1.0)
    if not rows:  # runs made before the per-discretisation profiles
        ds = runs.responses["wall_profile"]
        plot_wall_profile(ds, ax=axes[0])
        cases = [(ds.attrs.get("wall_kernel", "continuum"), int(ds.attrs["refine"]))]
        rows = [float(ds["ratio"].values[0]) - 1.0]
    v = [discretisation("local relaxation next to a wall, excess over the bulk", 0.35,
                        "section 2.3 (\"around 35 % higher\")",
                        {f"{k} kernel, refine {r}": x for (k, r), x in zip(cases, rows,
                                                                           strict=True)},
                        tol=0.15 * 0.35, paper_text="around 0.35",
                        why="the excess of a block-sized event next to a wall is a number of "
                            "the discretisation (the continuum limit is 42 %, refine 8; "
                            "docs/walls.md, Fig. 3)")]
    data = _points({"refine": ([r for _, r in cases], "1", "subblocks per block edge"),
                    "continuum_kernel": ([k == "continuum" for k, _ in cases], "1",
                                         "1: continuum wall kernel, 0: lattice kernel"),
                    "excess": (rows, "1", "self-response next to the wall / bulk - 1")})
    return FigureResult(fig, {"wall_profile": runs.responses["wall_profile"],
                              "excess_by_discretisation": data}, v)


@register("fig04", "Displacement field of a single event between walls",
          "Displacement field induced by a single plastic event (located in the white square). "
          "The white arrows show the direction of the field, while the colour code represents "
          "the displacement amplitude (brighter colours indicate higher amplitude). Walls, "
          "drawn as red lines, are present at the top and at the bottom of the system.")
def fig04(runs) -> FigureResult:
    from ..plotting.response import plot_displacement

    ds = runs.responses["channel"]
    fig, axes = _figure(1, width=6.4)
    plot_displacement(ds, ax=axes[0])
    u = np.hypot(ds["u_x"].values, ds["u_y"].values)
    edge = float(max(u[0].max(), u[-1].max()) / u.max())
    v = [not_comparable("displacement field", "a map, no number", "Fig. 4",
                        "the paper states no number for this figure",
                        ours=f"max |u| on the wall rows / max |u| = {edge:.3g}")]
    return FigureResult(fig, {"response": ds}, v)


# ------------------------------------------------------------------------------- Fig. 5
@register("fig05", "Flow curve and Herschel-Bulkley fit",
          "(Crosses) Experimental and (dots) simulated flow curve. The experimental were "
          "obtained by Goyon et al. for an emulsion of ~6.5 um silicon oil droplets in a "
          "water-glycerin mixture at volume fraction phi = 75 %. The solid line is a guide to "
          "the eye.")
def fig05(runs) -> FigureResult:
    from ..plotting import plot_flow_curve

    fc = runs.flowcurve
    fig, axes = _figure(1)
    plot_flow_curve(fc, ax=axes[0])
    a = fc.attrs
    n, ne = a.get("hb_n", math.nan), a.get("hb_n_err", math.nan)
    window = (f"rates {a['hb_rate_min']:g} to {a['hb_rate_max']:g}" if "hb_n" in a
              else a.get("hb_error", "no fit"))
    v = [compare(f"Herschel-Bulkley exponent n ({window})", 0.5,
                 "section 3.1 (\"n ≃ 0.5\", the emulsions the model is fitted to)", n, ne,
                 tol=0.15 * 0.5,
                 why="the fitted n depends on the window of rates (docs/flowcurve.md)",
                 paper_text="≃ 0.5"),
         not_comparable("flow curve against the experiment", "Goyon et al.'s flow curve",
                        "Fig. 5 caption", "the experimental data are not shipped here",
                        ours=f"plateau sigma_d = {_sigma_d(runs):.4g} sigma_y")]
    return FigureResult(fig, {"flowcurve": fc}, v)


# ------------------------------------------------------------------------------- Figs. 6-9
_FIG6_STRESSES = (0.36, 0.48, 0.60, 0.72)
_FIG6_PA = (141.0, 188.0, 235.0, 282.0)
_FIG9_STRESSES = (0.75, 1.0, 1.25, 1.52)
_FIG9_PA = (45.0, 60.0, 75.0, 91.0)
#: Fig. 9 at a width the paper implies (7-10 blocks, issue 24), width 16 drawn beside it
_FIG9_WIDTH = 8


def _unit_row(quantity: str, pascal, model, source: str, runs) -> Verdict:
    scale = np.asarray(pascal) / np.asarray(model)
    spread = float(scale.max() / scale.min() - 1.0)
    sd = _sigma_d(runs)
    return not_comparable(
        quantity, f"{scale.mean():.1f} Pa per sigma_y (spread {spread:.1%} over the pairs)",
        source, "fitting the stress and time scales needs the experimental curves, not shipped "
                "here (epmflow calibrate does it from a measured flow curve)",
        ours=f"our plateau sigma_d = {sd:.4g} sigma_y would be {sd * scale.mean():.3g} Pa")


@register("fig06", "Velocity profiles",
          "(Crosses) Experimental and (dots) simulated velocity profiles, for stresses at the "
          "wall sigma_w = 141 Pa, 188 Pa, 235 Pa, 282 Pa, corresponding to sigma_w = 0.36, "
          "0.48, 0.60, 0.72 in model units, from top to bottom. The experimental data are a "
          "courtesy of Jop et al. The model time and stress units have been rescaled to match "
          "the experimental data.")
def fig06(runs) -> FigureResult:
    from ..plotting.channel import plot_velocity_profile

    w = _nearest_width(runs, 16)
    chans = _runs_at(runs, w, _FIG6_STRESSES)
    fig, axes = _figure(1)
    plot_velocity_profile(chans, ax=axes[0])
    _title(axes[0], f"width {w}")
    sd = _sigma_d(runs)
    rows = []
    for d in chans:
        v = np.abs(d["velocity_mean"].values)
        plug = np.abs(d["line_stress_xy"].values) <= sd
        spread = float(1.0 - v[plug].min() / v.max()) if plug.any() and v.max() > 0 else np.nan
        rows.append((d.attrs["wall_stress"], int(plug.sum()), spread, float(v.max())))
    data = _points({"wall_stress": ([r[0] for r in rows], "sigma_y", "stress at the walls"),
                    "plug_rows": ([r[1] for r in rows], "1", "rows with |sigma| <= sigma_d"),
                    "plug_velocity_spread": ([r[2] for r in rows], "1",
                                             "1 - v_min / v_max over the plug rows"),
                    "max_velocity": ([r[3] for r in rows], "a/tau", "largest |v_mean|")})
    with_plug = [r for r in rows if r[1] > 0]
    worst = max((r[2] for r in with_plug), default=np.nan)
    v = [check("a plug at the centre: the velocity varies little across the rows with "
               "|sigma| <= sigma_d", "a plug, convected but not sheared", "section 3.2",
               f"{len(with_plug)} of {len(rows)} runs with plug rows; largest spread "
               f"1 - v_min/v_max = {_fmt(worst)}",
               bool(with_plug) and worst < 0.05 if with_plug else None,
               "agrees when the spread is below 5 % of v_max in every run with plug rows"),
         not_comparable("velocity profiles against the experiment", "Jop et al.'s profiles",
                        "Fig. 6 caption", "the experimental data are not shipped here"),
         _unit_row("stress unit of Figs. 5-6", _FIG6_PA, _FIG6_STRESSES, "Fig. 6 caption",
                   runs)]
    profiles = _stack(chans, ["velocity_mean", "line_stress_xy"])
    return FigureResult(fig, {"profiles": profiles, "plug": data}, v)


@register("fig07", "Yield angles across the channel",
          "Principal direction theta in [-45 deg, 45 deg] of plastic events as a function of "
          "the position in the channel. Channel width: 12. sigma_w = 0.6 in model units. The "
          "vertical dashed lines delimit the 'plug', i.e., the region where |<sigma_xy>| <= "
          "sigma_d. The bars give the standard deviation.")
def fig07(runs) -> FigureResult:
    from ..plotting.channel import plot_yield_angles

    w = _nearest_width(runs, 12)
    s = min(runs.stresses(w), key=lambda x: abs(x - 0.6))
    d = runs.channel(w, s)
    sd = _sigma_d(runs)
    fig, axes = _figure(1)
    plot_yield_angles(d, ax=axes[0], sigma_d=sd)
    _title(axes[0], f"width {w}, sigma_w {s:g}")
    plug = np.abs(d["line_stress_xy"].values) <= sd
    ok = d["yield_count"].values > 0
    std = d["yield_angle_std"].values
    inside = float(np.nanmean(std[plug & ok])) if (plug & ok).any() else np.nan
    outside = float(np.nanmean(std[~plug & ok])) if (~plug & ok).any() else np.nan
    known = np.isfinite(inside) and np.isfinite(outside)
    v = [check("spread of the yield angle in the plug vs in the sheared rows",
               "broadly dispersed in the plug", "section 3.2",
               f"mean std {_fmt(inside)} deg (plug) / {_fmt(outside)} deg (sheared)",
               inside > outside if known else None,
               "agrees when the plug's spread is larger" if known
               else "no yield events in the plug in these runs")]
    return FigureResult(fig, {"yield_angles": d[["yield_angle_mean", "yield_angle_std",
                                                  "yield_count", "line_stress_xy"]]}, v)


@register("fig08", "Intermittency of the maximal velocity",
          "Time variations of the maximal velocity in the channel, rescaled by its average "
          "value over time, for two channel widths: (solid red line) 24 blocks, (dotted blue "
          "line) 6 blocks.")
def fig08(runs) -> FigureResult:
    from ..plotting.channel import plot_max_velocity

    narrow, wide = _nearest_width(runs, 6), _nearest_width(runs, 24)
    s = 0.48
    pair = [runs.channel(w, min(runs.stresses(w), key=lambda x: abs(x - s)))
            for w in (wide, narrow)]
    fig, axes = _figure(1, width=7.0)
    plot_max_velocity(pair, ax=axes[0])
    cv, cv_err = [], []
    for d in pair:
        m = _after(d, "max_velocity")
        cv.append(float(m.std() / m.mean()))
        # a block bootstrap over 20 consecutive stretches of the series (the velocity is
        # correlated in time)
        blocks = np.array_split(m, 20)

        def cv_of(picked):
            x = np.concatenate(picked)
            return float(x.std() / x.mean())

        cv_err.append(bootstrap(cv_of, blocks))
    err = math.hypot(cv_err[0], cv_err[1])
    v = [bound("relative fluctuation std/mean of v_max: narrow minus wide channel",
               "intermittency more acute for narrow channels", "section 3.2, Fig. 8",
               cv[1] - cv[0], err, 0.0, above=True,
               rule="the narrow channel's is larger; errors by a block bootstrap over the "
                    "series",
               ours=f"width {narrow}: {_fmt(cv[1], cv_err[1])}, width {wide}: "
                    f"{_fmt(cv[0], cv_err[0])}")]
    data = xr.Dataset({f"max_velocity_w{d.sizes['y']}": d["max_velocity"].rename(
        {"time": f"time_w{d.sizes['y']}"}) for d in pair})
    return FigureResult(fig, {"max_velocity": data}, v)


@register("fig09", "Velocity profiles against the bulk prediction",
          "Velocity profiles across the channel, for sigma_w = 45, 60, 75, 91 Pa, i.e., "
          "sigma_w = 0.75, 1.0, 1.25, 1.52 in model units, from top to bottom: (dashed line) "
          "simulation results, (solid line) predictions based on the numerical bulk flow "
          "curve. The crosses are experimental data obtained by Goyon et al. Note that the "
          "curves have been shifted with respect to each other for clarity.")
def fig09(runs) -> FigureResult:
    from ..analysis.cooperativity import bulk_prediction
    from ..analysis.flowcurve import batch_sem
    from ..plotting.channel import plot_velocity_profile

    widths = sorted({_nearest_width(runs, _FIG9_WIDTH), _nearest_width(runs, 16)})
    fig, axes = _figure(len(widths))
    rows = []
    for ax, w in zip(axes, widths, strict=True):
        chans = _runs_at(runs, w, _FIG9_STRESSES)
        plot_velocity_profile(chans, ax=ax, flowcurve=runs.flowcurve, relative=False)
        _title(ax, f"width {w}: dots simulation, lines bulk prediction")
        for d in chans:
            qb = abs(float(bulk_prediction(d, runs.flowcurve)["flow_rate_bulk"]))
            q, q_sem = batch_sem(np.abs(_after(d, "flow_rate")))
            rows.append((w, d.attrs["wall_stress"], q, q_sem, qb))
    dev = np.array([q / qb - 1.0 if qb > 0 else np.nan for *_, q, _, qb in rows])
    dev_err = np.array([e / qb if qb > 0 else np.nan for *_, e, qb in rows])
    data = _points({"width": ([r[0] for r in rows], "a", "channel width"),
                    "wall_stress": ([r[1] for r in rows], "sigma_y", "stress at the walls"),
                    "flow_rate": ([r[2] for r in rows], "a^2/tau", "measured |Q|"),
                    "flow_rate_sem": ([r[3] for r in rows], "a^2/tau",
                                      "batch-means error of |Q|"),
                    "flow_rate_bulk": ([r[4] for r in rows], "a^2/tau",
                                       "|Q| of the bulk prediction"),
                    "relative_deviation": (dev, "1", "Q / Q_bulk - 1")})
    v = []
    for w in widths:
        sel = np.array([r[0] == w for r in rows])
        if not np.isfinite(dev[sel]).any():
            continue
        k = int(np.nanargmax(np.abs(dev[sel])))
        worst, err = float(abs(dev[sel][k])), float(dev_err[sel][k])
        where = ", ".join(f"{r[1]:g}" for r in rows if r[0] == w)
        v.append(bound(f"flow rate against the bulk prediction, largest |Q / Q_bulk - 1|, "
                       f"width {w}", "small deviations", "section 4.2", worst, err, 0.10,
                       above=False, rule="small read as below 10 % at every wall stress; "
                                         "error of Q by batch means",
                       ours=f"{_fmt(worst, err)} over sigma_w {where}"
                            + (" (the paper's width)" if w == widths[0] and len(widths) > 1
                               else "")))
    v += [
         _unit_row("stress unit of Fig. 9 (another emulsion)", _FIG9_PA, _FIG9_STRESSES,
                   "Fig. 9 caption", runs)]
    return FigureResult(fig, {"flow_rates": data}, v)


# ------------------------------------------------------------------------------- Figs. 10-11
_FIG15_WIDTHS = (8, 16, 24)  # Fig. 15 caption
_POOR_RHO = 0.5  # Fig. 11: "poor correlation" read as a Spearman rho below this
_FIG10_STRESSES = (0.20, 0.28, 0.36, 0.48, 0.60, 0.72)


def _xi_fits(runs):
    from ..analysis.cooperativity import fit_channel_xi0

    w = _nearest_width(runs, 12)
    chans = _runs_at(runs, w, _FIG10_STRESSES)
    fits = {form: fit_channel_xi0(chans, runs.flowcurve, form=form)
            for form in ("constant", "power")}
    return w, chans, fits


_XI0_PAPER = (0.03702, 0.01146)  # Fig. 10 caption: constant xi, power-law prefactor


@register("fig10", "Fluidity profiles and the cooperativity length",
          "Fluidity profiles for N_y = 12, for sigma_w = 0.20, 0.28, 0.36, 0.48, 0.60, 0.72 in "
          "model units. Filled circles: numerical results, dashed green line: solution of the "
          "fluidity diffusion equation with xi = 0.03702, solid blue line: solution with "
          "xi = 0.01146 gamma_dot^-0.25. The thin dash-dotted lines represent the bulk "
          "fluidity f_bulk. Note that the curves are shifted with respect to each other for "
          "clarity.")
def fig10(runs) -> FigureResult:
    from ..plotting.cooperativity import plot_fluidity_fits

    w, chans, fits = _xi_fits(runs)
    fig, axes = _figure(1, width=6.6, height=4.6)
    fmax = max(float(np.nanmax(d["fluidity"].values)) for d in chans)
    plot_fluidity_fits(chans, [fits["constant"][0], fits["power"][0]], ax=axes[0],
                       offset=0.25 * fmax)
    _title(axes[0], f"width {w}, profiles shifted for clarity")
    fc, fp = fits["constant"][0], fits["power"][0]
    # the unit check: in block units the paper's xi0 would leave the rows next to the walls at
    # f_bulk (the deviation decays as exp(-d / xi) from the wall; d = 0.5 a at the first row)
    pts = fits["constant"][1]
    edge = []
    for k in np.unique(pts["run"].values):
        sel = pts["run"].values == k
        y, f, fb = (pts[n].values[sel] for n in ("y", "fluidity", "fluidity_bulk"))
        for j in (np.argmin(y), np.argmax(y)):
            if fb[j] > 0 and np.isfinite(f[j]):
                edge.append(abs(f[j] / fb[j] - 1.0))
    measured = float(np.median(edge)) if edge else np.nan
    blocks = math.exp(-0.5 / _XI0_PAPER[0])
    unit = (f"read in block units, xi0 = {_XI0_PAPER[0]} a would leave the rows next to the "
            f"walls within exp(-0.5 / {_XI0_PAPER[0]}) = {blocks:.1e} of f_bulk; ours depart "
            f"by {_fmt(measured)} (median |f / f_bulk - 1|), so the paper's unit is not the "
            "block; the two prefactors are compared by their ratio, which has no length unit")
    ratio = fc.xi0 / fp.xi0 if fp.xi0 else np.nan
    ratio_err = ratio * math.hypot(fc.xi0_err / fc.xi0, fp.xi0_err / fp.xi0) if fp.xi0 else np.nan
    paper_ratio = _XI0_PAPER[0] / _XI0_PAPER[1]
    # the paper's prefactors to half a unit of their last digit
    paper_tol = paper_ratio * (0.000005 / _XI0_PAPER[0] + 0.000005 / _XI0_PAPER[1])
    v = [not_comparable("xi0, constant xi (least squares over the profiles)",
                        f"{_XI0_PAPER[0]}", "Fig. 10 caption", unit,
                        ours=f"{_fmt(fc.xi0, fc.xi0_err)} a"),
         not_comparable("xi0, xi = xi0 (gamma_dot tau)^-1/4", f"{_XI0_PAPER[1]}",
                        "Fig. 10 caption", "the same length unit as the constant's",
                        ours=f"{_fmt(fp.xi0, fp.xi0_err)} a"),
         compare("ratio of the prefactors, constant xi / power-law xi0 (no length unit)",
                 paper_ratio, "Fig. 10 caption (0.03702 / 0.01146)", ratio, ratio_err,
                 tol=paper_tol, paper_text=f"{paper_ratio:.4g}",
                 why="errors of the two fits combined as independent"),
         check("the power law fits better than the constant (rms residual)",
               "both reasonable, neither accurate over the whole range", "section 4.2",
               f"{fp.rms_residual:.3g} (power) / {fc.rms_residual:.3g} (constant)", None,
               "the paper gives no residuals")]
    return FigureResult(fig, {"constant": fits["constant"][1], "power": fits["power"][1]}, v)


@register("fig11", "Relative deviation from the bulk vs the Babel number",
          "Relative deviations delta f / f of the local fluidity f from the bulk fluidity "
          "f_bulk(sigma) measured in simulations, where sigma is the local shear stress, as a "
          "function of the estimated Babel number Ba = (xi0 grad sigma / (sigma - "
          "sigma_d))^2. We have set xi0 to 0.037 (see Fig. 10). Data only include regions "
          "where sigma > sigma_d, but cover various applied pressures and channel widths: 6, "
          "10, 16, 24 blocks.")
def fig11(runs) -> FigureResult:
    from ..analysis.cooperativity import collect_babel
    from ..plotting.cooperativity import plot_babel

    _, _, fits = _xi_fits(runs)
    xi0 = fits["constant"][0].xi0
    babel = collect_babel(list(runs.channels.values()), runs.flowcurve, xi0)
    fig, axes = _figure(1)
    plot_babel(babel, ax=axes[0])
    rho, p = babel.attrs.get("spearman_rho", np.nan), babel.attrs.get("spearman_pvalue", np.nan)
    known = np.isfinite(rho) and np.isfinite(p)
    ba, dev, run = (babel[n].values for n in ("babel", "relative_deviation", "run"))
    ok = np.isfinite(ba) & np.isfinite(dev)
    by_run = [np.flatnonzero(ok & (run == k)) for k in np.unique(run[ok])]

    def spearman(picked):
        from scipy.stats import spearmanr

        idx = np.concatenate(picked) if picked else np.array([], int)
        return float(spearmanr(ba[idx], dev[idx])[0]) if idx.size >= 3 else np.nan

    rho_err = bootstrap(spearman, by_run)  # over runs: the rows of one run are correlated
    n_rows = babel.sizes.get("point", 0)
    v = [check("delta f / f grows with Ba (Spearman rank correlation)",
               "a global trend towards larger deviations for larger Ba", "section 4.2",
               f"rho = {_fmt(rho, rho_err)} (p = {p:.2g}) over {n_rows} rows of "
               f"{len(by_run)} runs, xi0 = {xi0:.3g} (our Fig. 10 fit; the rank does not "
               "depend on it)",
               (rho - 2 * rho_err > 0 if np.isfinite(rho_err) else rho > 0) and p < 0.05
               if known else None,
               "agrees when rho > 2 errors (bootstrap over runs) above 0, p < 0.05" if known
               else "too few rows"),
         bound("the correlation is poor: Spearman rho", "\"but poor correlations\"",
               "section 4.2", rho, rho_err, _POOR_RHO, above=False,
               rule=f"poor read as rho < {_POOR_RHO:g} (the customary bands: below 0.3 weak, "
                    "0.3-0.5 low, 0.5-0.7 moderate, above 0.7 strong); error by a bootstrap "
                    "over runs")]
    return FigureResult(fig, {"babel": babel}, v)


# ------------------------------------------------------------------------------- Figs. 12-16
def _fluct_min(d: xr.Dataset, sd: float) -> float:
    g = d["shear_rate_fluctuation"].values
    plug = np.abs(d["line_stress_xy"].values) <= sd
    return float(np.nanmin(g[plug])) if plug.any() else float(np.nanmin(g))


@register("fig12", "Shear-rate fluctuation profiles",
          "Shear rate fluctuations delta gamma_dot(y) (averaged along the x-direction), for "
          "sigma_w = 141 Pa, 188 Pa, 235 Pa, 282 Pa (identical to Fig. 6), from bottom to top. "
          "(x) Experimental data collected by Jop et al., (solid lines) numerical results for "
          "N_y = 16.")
def fig12(runs) -> FigureResult:
    from ..plotting.channel import plot_shear_rate_fluctuation

    w = _nearest_width(runs, 16)
    chans = _runs_at(runs, w, _FIG6_STRESSES)
    fig, axes = _figure(1)
    plot_shear_rate_fluctuation(chans, ax=axes[0])
    _title(axes[0], f"width {w}")
    sd = _sigma_d(runs)
    mins = [_fluct_min(d, sd) for d in chans]
    ratios = []  # fluctuation / |mean shear rate| over the plug rows: shear without mean shear
    for d in chans:
        plug = np.abs(d["line_stress_xy"].values) <= sd
        if plug.any():
            g = float(np.nanmean(d["shear_rate_fluctuation"].values[plug]))
            m = float(np.nanmean(np.abs(d["shear_rate_mean"].values[plug])))
            ratios.append(g / m if m > 0 else np.inf)
    worst = min(ratios) if ratios else np.nan
    v = [check("finite shear-rate fluctuations in the plug: fluctuation / |mean shear rate| "
               "over the plug rows", "finite (Jop et al.; sparse plastic events in the plug)",
               "section 4.3",
               f"smallest ratio {_fmt(worst)} over {len(ratios)} runs with plug rows; plug "
               "minima " + ", ".join(f"{m:.3g}" for m in mins),
               bool(worst > 2.0) if ratios else None,
               "agrees when the plug's fluctuations exceed twice its mean shear rate in "
               "every run (a plug without events, or one merely sheared slowly, fails)"
               if ratios else "no plug rows in these runs"),
         not_comparable("fluctuation profiles against the experiment",
                        "semi-quantitative agreement away from the walls", "section 4.3",
                        "Jop et al.'s data are not shipped here")]
    data = _stack(chans, ["shear_rate_fluctuation"])
    return FigureResult(fig, {"fluctuation": data}, v)


@register("fig13", "Fluctuation profiles vs channel width",
          "Shear rate fluctuation profiles for a given stress at the wall, sigma_w = 0.48 in "
          "model units, for different channel widths: (fuchsia) 6, (red) 10, (green) 16, and "
          "(blue) 24 blocks, in descending order of minimal values.")
def fig13(runs) -> FigureResult:
    from ..plotting.channel import plot_shear_rate_fluctuation

    chans = [runs.channel(w, 0.48) for w in runs.widths() if (w, 0.48) in runs.channels]
    fig, axes = _figure(1)
    plot_shear_rate_fluctuation(chans, ax=axes[0])
    sd = _sigma_d(runs)
    mins = [_fluct_min(d, sd) for d in chans]
    widths = [d.sizes["y"] for d in chans]
    ok = bool(len(mins) > 1 and np.all(np.diff(mins) < 0))
    v = [check("plug fluctuation (minimum) falls as the width grows",
               "descending order of minimal values with the width", "Fig. 13 caption, "
               "section 4.3", ", ".join(f"W={w}: {m:.3g}" for w, m in zip(widths, mins,
                                                                           strict=True)),
               ok if len(mins) > 1 else None, "agrees when strictly decreasing")]
    data = _points({"width": (widths, "a", "channel width"),
                    "plug_fluctuation": (mins, "1/tau", "smallest shear-rate fluctuation "
                                                         "of the plug rows")})
    return FigureResult(fig, {"minima": data}, v)


def _loglog(x, y):
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if ok.sum() < 3:
        return np.nan, np.nan
    slope, icpt = np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)
    scatter = float(np.std(np.log(y[ok]) - (slope * np.log(x[ok]) + icpt)))
    return float(slope), scatter


@register("fig14", "Plastic fraction vs fluidity",
          "Time-averaged fraction of plastic blocks <n_plast> on a given streamline as a "
          "function of the mean fluidity <f> on that line, for diverse applied pressures and "
          "various channel widths: 6, 10, 16, 24 blocks. Inset: <n_plast> vs. the mean shear "
          "rate <gamma_dot> on the line.")
def fig14(runs) -> FigureResult:
    from ..analysis.cooperativity import inert_rows, plastic_fraction_vs_fluidity
    from ..plotting.cooperativity import plot_plastic_vs_fluidity

    every = list(runs.channels.values())
    pf = plastic_fraction_vs_fluidity(every)
    fig, axes = _figure(1)
    plot_plastic_vs_fluidity(pf, ax=axes[0])
    # inset: <n_plast> against the mean shear rate on the line, the rows of the main panel
    rate, frac = [], []
    for d in every:
        f, n = d["fluidity"].values, d["line_plastic_fraction"].values
        keep = np.isfinite(f) & np.isfinite(n) & ~inert_rows(d)
        rate.append(np.abs(d["shear_rate_mean"].values[keep]))
        frac.append(n[keep])
    rate, frac = np.concatenate(rate), np.concatenate(frac)
    inset = axes[0].inset_axes([0.62, 0.1, 0.35, 0.33])
    pos = (rate > 0) & (frac > 0)
    inset.loglog(rate[pos], frac[pos], ".", ms=2, color="0.3")
    inset.set_xlabel(r"$\langle\dot\gamma\rangle$", fontsize="x-small", labelpad=0)
    inset.set_ylabel(r"$\langle n_{plast}\rangle$", fontsize="x-small", labelpad=0)
    inset.tick_params(labelsize="xx-small")
    f, n, run = pf["fluidity"].values, pf["plastic_fraction"].values, pf["run"].values
    upper = f >= np.nanmedian(f)
    slope, _ = _loglog(f[upper], n[upper])
    groups = [np.flatnonzero(upper & (run == k)) for k in np.unique(run[upper])]

    def refit(picked):
        idx = np.concatenate(picked)
        return _loglog(f[idx], n[idx])[0]

    slope_err = bootstrap(refit, groups)
    rate_slope, _ = _loglog(rate, frac)
    v = [compare("log-log slope of <n_plast> vs <f> (rows above the median fluidity)", 1.0,
                 "section 4.3 (\"depend linearly\")", slope, slope_err, tol=0.15,
                 paper_text="1 (linear)",
                 why="error by a bootstrap over runs"),
         check("fewer plastic blocks than proportional at low fluidity",
               "discrepancies at low values of the fluidity (the plug)", "section 4.3",
               f"30 % departure below f = {_fmt(pf.attrs.get('departure_fluidity', np.nan))}",
               bool(np.isfinite(pf.attrs.get("departure_fluidity", np.nan))),
               "agrees when some low-fluidity rows depart by > 30 %"),
         not_comparable("inset: <n_plast> vs the mean shear rate on the line",
                        "drawn, no number stated", "Fig. 14 inset",
                        "the paper states no number for the inset",
                        ours=f"log-log slope {_fmt(rate_slope)} over {int(pos.sum())} rows")]
    data = _points({"shear_rate": (rate, "1/tau", "|mean shear rate| of the row"),
                    "plastic_fraction": (frac, "1", "time-averaged plastic fraction of the "
                                                    "row")})
    return FigureResult(fig, {"plastic_vs_fluidity": pf, "inset": data}, v)


@register("fig15", "Shear-rate fluctuations vs fluidity",
          "Shear rate fluctuations delta gamma_dot on a given streamline as a function of the "
          "mean fluidity <f> on that line, for diverse applied pressures and various channel "
          "widths: 8, 16, 24 blocks.")
def fig15(runs) -> FigureResult:
    from ..analysis.cooperativity import inert_rows
    from ..plotting.cooperativity import plot_fluctuation_vs_fluidity

    widths = [w for w in _FIG15_WIDTHS if w in runs.widths()] or runs.widths()
    every = [runs.channel(w, s) for w in widths for s in runs.stresses(w)]
    fig, axes = _figure(1, width=7.2)
    plot_fluctuation_vs_fluidity(every, ax=axes[0])
    if axes[0].get_legend():
        axes[0].get_legend().remove()
    _title(axes[0], "widths " + ", ".join(str(w) for w in widths))
    rows = []  # per run: (f, fluctuation, plastic fraction) of the rows where all are > 0
    for d in every:
        f, g = d["fluidity"].values, d["shear_rate_fluctuation"].values
        n = d["line_plastic_fraction"].values
        keep = ~inert_rows(d) & np.isfinite(f) & np.isfinite(g) & np.isfinite(n)
        keep &= (f > 0) & (g > 0) & (n > 0)
        rows.append(np.stack([f[keep], g[keep], n[keep]]))

    def scatters(picked):
        a = np.concatenate(picked, axis=1)
        return _loglog(a[0], a[1]), _loglog(a[0], a[2])

    (slope, scatter), (_, scatter14) = scatters(rows)
    diff_err = bootstrap(lambda p: np.subtract(*[s[1] for s in scatters(p)]), rows)
    v = [bound("rms scatter in log about a power law in <f>: fluctuation minus plastic "
               "fraction (the same rows)", "much less clear than for the plastic fraction "
               "(Fig. 14)", "section 4.3", scatter - scatter14, diff_err, 0.0, above=True,
               rule="the fluctuations scatter more; error by a bootstrap over runs",
               ours=f"{_fmt(scatter)} (slope {_fmt(slope)}) - {_fmt(scatter14)} = "
                    f"{_fmt(scatter - scatter14, diff_err)}")]
    f = np.concatenate([d["fluidity"].values for d in every])
    g = np.concatenate([d["shear_rate_fluctuation"].values for d in every])
    data = _points({"fluidity": (f, "1/(sigma_y tau)", "row fluidity"),
                    "shear_rate_fluctuation": (g, "1/tau", "row shear-rate fluctuation")})
    return FigureResult(fig, {"fluctuation_vs_fluidity": data}, v)


def _local_deviation(chans, fc, sd):
    """Per run: ``stress / bulk stress at the local rate - 1`` of the medium's rows next to the
    walls (the wall rows; with centre walls the first rows inside them, the inert wall rows'
    rates not including their sources)."""
    lr, ls = np.log(fc["shear_rate"].values), np.log(fc["stress"].values)
    out = []
    for d in chans:
        rate = np.abs(d["shear_rate_mean"].values)
        stress = np.abs(d["line_stress_xy"].values)
        from ..analysis.cooperativity import inert_rows

        live = d["fluidity"].notnull().values if "fluidity" in d else np.ones(rate.size, bool)
        medium = np.flatnonzero(live & ~inert_rows(d))  # centre walls: not the wall rows
        rows = [medium[0], medium[-1]] if medium.size else []
        dev = [stress[j] / math.exp(np.interp(math.log(rate[j]), lr, ls)) - 1.0
               for j in rows if rate[j] > 0 and stress[j] > sd]
        out.append(float(np.mean(dev)) if dev else np.nan)
    return out


@register("fig16", "Local flow curve in a wide channel",
          "Local shear stress as a function of the local shear rate, for various applied "
          "pressures for a channel width of 24 blocks. The corresponding stresses at the walls "
          "are: sigma_w = 0.2, 0.2, ~0.4, ~0.5, 0.6.")
def fig16(runs) -> FigureResult:
    w = _nearest_width(runs, 24)
    return _local_flow_curve_figure(
        runs, _runs_at(runs, w), f"width {w}",
        "wall rows: local stress / bulk stress at the local rate - 1",
        "slight deviations, much weaker than at rough walls", "section 5.1", below=True)


def _local_flow_curve_figure(runs, chans, title, quantity, paper, source,
                             below: bool) -> FigureResult:
    """Figs. 16-17: the local flow curve of ``chans`` against the bulk one, and the verdict
    on the largest deviation next to the walls: below 5 % (``below``, plain walls) or above
    (wall noise)."""
    from ..plotting.cooperativity import plot_local_flow_curve

    fig, axes = _figure(1)
    plot_local_flow_curve(chans, runs.flowcurve, ax=axes[0])
    if title:
        _title(axes[0], title)
    dev = _local_deviation(chans, runs.flowcurve, _sigma_d(runs))
    worst = float(np.nanmax(np.abs(dev))) if np.isfinite(dev).any() else np.nan
    ok = None if not np.isfinite(worst) else (worst < 0.05 if below else worst > 0.05)
    rule = ("agrees when below 5 % at every wall stress" if below else
            "agrees when above 5 % (stronger than without noise, Fig. 16)")
    v = [check(quantity, paper, source, f"largest |mean| {_fmt(worst)}", ok, rule)]
    data = _stack(chans, ["shear_rate_mean", "line_stress_xy"])
    return FigureResult(fig, {"local_flow_curve": data}, v)


# ------------------------------------------------------------------------------- Figs. 17-18
@register("fig17", "Local flow curve with wall noise",
          "Local shear stress sigma(y) vs local shear rate gamma_dot(y) (averaged on "
          "streamlines y = cst) in the microchannel, when fictitious mechanical noise sources "
          "of intensity eps_dot_xy^fict pl = +-4.5 are added on a fraction (1/3) of blocks on "
          "the wall lines. sigma_w = 0.36, 0.48, 0.8, 1.0, 1.1 in model units. Solid line: "
          "macroscopic flow curve.")
def fig17(runs) -> FigureResult:
    return _local_flow_curve_figure(
        runs, [runs.noise[s] for s in sorted(runs.noise)], None,
        "wall rows: local stress / bulk stress at the local rate - 1, with wall noise",
        "deviations qualitatively similar to Goyon's at rough walls", "section 5.3",
        below=False)


@register("fig18", "Fluctuation profiles with wall noise",
          "Shear rate fluctuation profiles in the presence of fictitious plastic events along "
          "the walls. A third of the blocks on wall lines have been randomly selected to "
          "release a constant plastic stress sigma_dot_xy^pl fict = 4.5 per unit time.")
def fig18(runs) -> FigureResult:
    quantity = "mean shear-rate fluctuation with / without wall noise (sigma_w 0.48)"
    paper = "a global increase of the fluctuations"
    from ..plotting.channel import plot_shear_rate_fluctuation

    chans = [runs.noise[s] for s in sorted(runs.noise)]
    fig, axes = _figure(1)
    plot_shear_rate_fluctuation(chans, ax=axes[0])
    s = min(runs.noise, key=lambda x: abs(x - 0.48))
    ref = runs.noise_reference
    if ref is None:
        v = [not_comparable(quantity, paper, "section 5.3", "no run without noise")]
    else:
        from ..analysis.cooperativity import inert_rows

        noisy = runs.noise[s]
        rows = np.flatnonzero(~inert_rows(noisy) & ~inert_rows(ref))
        g1 = noisy["shear_rate_fluctuation"].values[rows]
        g0 = ref["shear_rate_fluctuation"].values[rows]
        pairs = list(zip(g1, g0, strict=True))

        def ratio_of(picked):
            a = np.array(picked, dtype=float)
            return float(np.nanmean(a[:, 0]) / np.nanmean(a[:, 1]))

        ratio = ratio_of(pairs)
        err = bootstrap(ratio_of, pairs)
        v = [bound(quantity, paper, "section 5.3", ratio, err, 1.0, above=True,
                   rule="the noise raises the mean fluctuation; error by a bootstrap over "
                        "the medium's rows (paired)",
                   ours=f"{_fmt(ratio, err)} (sigma_w {s:g} with noise / "
                        f"{ref.attrs['wall_stress']:g} without, centre walls)")]
    data = _stack(chans, ["shear_rate_fluctuation"])
    return FigureResult(fig, {"fluctuation": data}, v)
