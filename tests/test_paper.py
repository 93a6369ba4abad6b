"""``epmflow paper --smoke``: every figure and the report from tiny runs; the verdicts are
computed from the runs; a second call reuses them; ``epmflow animate``."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from epmflow.cli import app
from epmflow.paper import FIGURES, make_runs
from epmflow.paper.beyond import CELL_FIGURES
from epmflow.paper.figures import VERDICTS, bound, discretisation
from epmflow.paper.report import _md_cell

pytest.importorskip("PIL")
runner = CliRunner()


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    res = runner.invoke(app, ["paper", "--smoke", "-o", str(out), "--no-progress"])
    assert res.exit_code == 0, res.output
    return out, res.output


def test_every_figure_and_the_report(smoke):
    from PIL import Image

    out, text = smoke
    assert set(FIGURES) == {f"fig{n:02d}" for n in (1, 3, 4, *range(5, 19))}  # 2 is a sketch
    for key in FIGURES:
        png = out / "figures" / f"{key}.png"
        with Image.open(png) as im:  # a drawn figure at 110 dpi, not a blank or broken file
            assert im.format == "PNG" and im.width >= 400 and im.height >= 200, key
            lo, hi = im.convert("L").getextrema()
            assert hi - lo > 100, key  # ink on paper
        assert (out / "figures" / f"{key}.pdf").read_bytes()[:5] == b"%PDF-", key
    html = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    for key in FIGURES:
        assert f"id='{key}'" in html and f"figures/{key}.png" in md
    # self-contained: every figure and the movie embedded, nothing loaded from elsewhere
    assert html.count("src='data:image/png;base64,") == len(FIGURES) + len(CELL_FIGURES)
    assert html.count("src='data:image/gif;base64,") == 1
    assert not re.search(r"src='(?!data:)", html)
    # the paper's numbers with their sources, ours beside them, a verdict on every row
    assert "0.03702" in html and "Fig. 10 caption" in html and "around 0.35" in html
    rows = re.findall(r"^\| \[Fig\. \d+\].*\| ([^|]+?)(?::.*)? \|$", md, flags=re.M)
    assert len(rows) >= len(FIGURES)
    assert set(rows) <= set(VERDICTS)  # every row ends in one of the verdicts
    counts = re.search(r"^(\d+) figures, (\d+) verdicts", text, flags=re.M)
    assert counts and int(counts[1]) == len(FIGURES) and int(counts[2]) == len(rows)
    assert "failed" not in text
    # beyond the paper (issue 26): the Couette cell's figures after the paper's, apart from them
    for doc in (html, md):
        start = doc.index("Beyond the paper: the wide-gap Couette cell")
        assert all(doc.index(f"id='{k}'") < start for k in FIGURES)
        for key in CELL_FIGURES:
            assert doc.index(f"id='{key}'") > start
    for key in CELL_FIGURES:
        assert (out / "figures" / f"beyond-{key}.png").stat().st_size > 5000
    assert (out / "data" / "beyond-couette_cell.nc").exists()
    assert len(list((out / "data").glob("fig*.nc"))) >= len(FIGURES) - 2


def test_second_call_reuses_every_run(smoke):
    """A second call with one run lost (a call killed before it finished) makes that one
    run again and reuses every other (one call for both checks: each call redraws every
    figure)."""
    out, _ = smoke
    victim = sorted((out / "runs" / "smoke" / "channels").glob("*seed0.nc"))[0]
    victim.unlink()
    res = runner.invoke(app, ["paper", "--smoke", "-o", str(out), "--no-progress"])
    assert res.exit_code == 0 and "1 run files made" in res.output, res.output
    assert re.search(r"made, [1-9]\d* reused", res.output)
    assert victim.exists()


def test_verdicts_follow_the_runs(smoke):
    """Numbers are computed, not typed: change a run and the verdict changes."""
    out, _ = smoke
    runs = make_runs("smoke", out / "runs" / "smoke", progress=False)
    base = FIGURES["fig05"].build(runs).verdicts[0]
    fc = runs.flowcurve.copy()
    fc.attrs.update(hb_n=0.9, hb_n_err=0.01)
    moved = FIGURES["fig05"].build(dataclasses.replace(runs, flowcurve=fc)).verdicts[0]
    assert moved.verdict == "differs" and "0.9" in moved.ours and moved.ours != base.ours
    # Fig. 8: make the wide channel the intermittent one (the narrow one's relative
    # fluctuations, doubled)
    v8 = FIGURES["fig08"].build(runs).verdicts[0]
    chans = dict(runs.channels)
    key = (24, 0.48)
    d = chans[key].copy()
    m, n = d["max_velocity"].values, chans[(6, 0.48)]["max_velocity"].values
    d["max_velocity"] = d["max_velocity"].copy(data=m.mean() * (1 + 2 * (n / n.mean() - 1)))
    chans[key] = d
    v8b = FIGURES["fig08"].build(dataclasses.replace(runs, channels=chans)).verdicts[0]
    assert v8.verdict == "agrees" and v8b.verdict == "differs"


def test_wall_noise_pages_are_computed(smoke):
    """Figs. 17-18 come from wall-noise runs (centre walls, a third of the wall blocks as
    sources): the page shows the verdicts the builders compute from those runs."""
    out, _ = smoke
    md = (out / "report.md").read_text()
    runs = make_runs("smoke", out / "runs" / "smoke", progress=False)
    assert len(runs.noise) == 2 and runs.noise_reference is not None
    assert sorted((out / "runs" / "smoke" / "noise").glob("*.nc"))
    for key in ("fig17", "fig18"):
        part = md.split(f"<a id='{key}'>")[1].split("## Fig.")[0]
        (v,) = FIGURES[key].build(runs).verdicts
        assert v.verdict != "not comparable"
        assert f"| {_md_cell(v.ours)} | {_md_cell(v.line())} |" in part


def test_animate_gif_frames_and_errors(smoke, tmp_path):
    from PIL import Image

    out, _ = smoke
    (run,) = (out / "runs" / "smoke" / "movie").glob("*seed0.nc")
    gif = tmp_path / "m.gif"
    res = runner.invoke(app, ["animate", str(run), "-o", str(gif), "--max-frames", "4",
                              "--no-progress"])
    assert res.exit_code == 0, res.output
    with Image.open(gif) as im:
        assert im.n_frames == 4
    from epmflow.io import open_dataset

    with open_dataset(run) as ds:
        n = ds.sizes["time"]
    res = runner.invoke(app, ["animate", str(run), "-o", str(gif), "--no-progress"])
    assert res.exit_code == 2 and "exists; use --overwrite" in res.output  # (issue 22)
    res = runner.invoke(app, ["animate", str(run), "-o", str(gif), "--no-progress",
                              "--overwrite"])
    with Image.open(gif) as im:
        assert im.n_frames == n
    res = runner.invoke(app, ["animate", str(run), "-o", str(tmp_path / "m.avi")])
    assert res.exit_code == 2 and "unknown movie format" in res.output
    without = next((out / "runs" / "smoke" / "channels").glob("*.nc"))
    res = runner.invoke(app, ["animate", str(without), "-o", str(tmp_path / "w.gif")])
    assert res.exit_code == 2 and "no snapshots" in res.output


def test_mp4_without_ffmpeg_is_one_line(smoke, tmp_path, monkeypatch):
    from epmflow.plotting import movie

    monkeypatch.setattr(movie, "_ffmpeg", lambda: None)
    (run,) = (smoke[0] / "runs" / "smoke" / "movie").glob("*seed0.nc")
    res = runner.invoke(app, ["animate", str(run), "-o", str(tmp_path / "m.mp4")])
    assert res.exit_code == 2 and "MP4 needs ffmpeg" in res.output
    assert len(res.output.strip().splitlines()) == 1


def test_one_size_only(tmp_path):
    res = runner.invoke(app, ["paper", "--smoke", "--quick", "-o", str(tmp_path)])
    assert res.exit_code == 2 and "choose one of" in res.output
    assert not any(tmp_path.iterdir())


def test_sizes_grow():
    from epmflow.paper import SIZES

    s, q, f = SIZES["smoke"], SIZES["quick"], SIZES["full"]
    assert s.lx < q.lx < f.lx and s.t_end < q.t_end < f.t_end
    assert set(f.channels) == set(q.channels) == {6, 8, 10, 12, 16, 24}
    assert f.channels[12] == (0.20, 0.28, 0.36, 0.48, 0.60, 0.72)  # Fig. 10's wall stresses
    for w in (8, 16):  # Fig. 9 at the paper's width (7-10 blocks) and at 16 beside it
        assert np.all(np.isin([0.75, 1.0, 1.25, 1.52], q.channels[w]))
    assert {8, 16, 24} <= set(s.channels)  # Fig. 15's widths


def _with_wall_deviation(ds, fc, factor):
    """``ds`` with the stress of its first and last rows set to ``factor`` times the bulk
    stress at their rate (boundary walls: the rows next to the walls)."""
    d = ds.copy(deep=True)
    rate = np.abs(d["shear_rate_mean"].values)
    bulk = np.exp(np.interp(np.log(rate), np.log(fc["shear_rate"].values),
                            np.log(fc["stress"].values)))
    s = d["line_stress_xy"].values.copy()
    for j in (0, -1):
        s[j] = np.sign(s[j]) * factor * bulk[j]
    d["line_stress_xy"] = d["line_stress_xy"].copy(data=s)
    return d


def test_wall_noise_builders(smoke):
    """Figs. 17-18 judge noise runs by their numbers (here stand-ins made from the width-24
    channel): Fig. 18 the mean fluctuation ratio against 1 with a bootstrap error, Fig. 17
    the largest wall-row deviation from the bulk curve against 5 %."""
    out, _ = smoke
    runs = make_runs("smoke", out / "runs" / "smoke", progress=False)
    ref = runs.channel(24, 0.48)
    for scale, verdict in ((2.0, "agrees"), (0.5, "differs"), (1.0, "not resolved")):
        noisy = ref.copy()
        noisy["shear_rate_fluctuation"] = ref["shear_rate_fluctuation"] * scale
        fake = dataclasses.replace(runs, noise={0.48: noisy}, noise_reference=ref)
        v18 = FIGURES["fig18"].build(fake).verdicts[0]
        assert v18.verdict == verdict and v18.ours.startswith(f"{scale:.4g}"), v18
    fc = runs.flowcurve
    for factor, verdict in ((1.3, "agrees"), (1.0, "differs")):
        fake = dataclasses.replace(runs, noise={0.48: _with_wall_deviation(ref, fc, factor)})
        (v17,) = FIGURES["fig17"].build(fake).verdicts
        assert v17.verdict == verdict, v17
        worst = float(v17.ours.split("largest |mean| ")[1].split()[0])
        assert worst == pytest.approx(factor - 1, abs=1e-9), v17.ours


def test_verdict_rules():
    """"agrees" / "differs" only when the runs decide; a number of the discretisation is
    "depends on the discretisation" when its cases straddle the paper's value."""
    ok = bound("q", "p", "s", 0.2, 0.01, 0.1, above=True, rule="r")
    assert ok.verdict == "agrees" and "above 0.1 by more than 2 errors" in ok.reason
    assert bound("q", "p", "s", 0.2, 0.01, 0.1, above=False, rule="r").verdict == "differs"
    tie = bound("q", "p", "s", 0.11, 0.01, 0.1, above=True, rule="r")
    assert tie.verdict == "not resolved" and "within 2 errors" in tie.reason
    assert bound("q", "p", "s", np.nan, 0.01, 0.1, True, "r").verdict == "not comparable"
    cases = {"a": 0.28, "b": 0.43, "c": 0.36}
    assert discretisation("q", 0.35, "s", cases, 0.05, "w").verdict == (
        "depends on the discretisation")
    assert discretisation("q", 0.35, "s", {"a": 0.33, "b": 0.37}, 0.05, "w").verdict == (
        "agrees")
    assert discretisation("q", 0.35, "s", {"a": 0.45, "b": 0.5}, 0.05, "w").verdict == (
        "differs")


def test_fig03_shows_every_discretisation(smoke):
    out, _ = smoke
    runs = make_runs("smoke", out / "runs" / "smoke", progress=False)
    res = FIGURES["fig03"].build(runs)
    (v,) = res.verdicts
    excess = res.data["excess_by_discretisation"]["excess"].values
    assert excess.size == 6  # two kernels x refine 1, 2, 4
    for k in ("continuum", "lattice"):
        for r in (1, 2, 4):
            x = float(runs.responses[f"wall_profile_{k}_r{r}"]["ratio"][0]) - 1
            assert f"{k} kernel, refine {r}: {x:.3g}" in v.ours
    assert excess.min() < 0.35 < excess.max()  # (smoke, 16 x 8: 0.30 ... 0.45)
    assert v.verdict == "depends on the discretisation"


def test_fig10_compares_the_ratio_and_spells_out_the_unit(smoke):
    from epmflow.analysis.cooperativity import fit_channel_xi0

    out, _ = smoke
    runs = make_runs("smoke", out / "runs" / "smoke", progress=False)
    const, power, ratio, _ = FIGURES["fig10"].build(runs).verdicts
    assert const.verdict == power.verdict == "not comparable"
    assert "exp(-0.5 / 0.03702) = 1.4e-06" in const.reason
    assert ratio.paper == "3.23" and ratio.verdict in ("agrees", "differs")
    chans = [runs.channel(12, s) for s in runs.stresses(12)]
    fc = fit_channel_xi0(chans, runs.flowcurve, form="constant")[0]
    fp = fit_channel_xi0(chans, runs.flowcurve, form="power")[0]
    assert ratio.ours.startswith(f"{fc.xi0 / fp.xi0:.4g}")


def test_fig14_has_its_inset_and_fig15_the_papers_widths(smoke):
    out, _ = smoke
    runs = make_runs("smoke", out / "runs" / "smoke", progress=False)
    res = FIGURES["fig14"].build(runs)
    (inset_ax,) = res.figure.axes[0].child_axes  # the panel's inset
    inset = res.data["inset"]
    n = sum(int((~np.isnan(d["fluidity"].values)).sum()) for d in runs.channels.values())
    assert 0 < inset.sizes["point"] <= n
    line = inset_ax.lines[0].get_xdata()
    assert np.all(line > 0) and line.size <= inset.sizes["point"]
    res15 = FIGURES["fig15"].build(runs)
    assert res15.figure.axes[0].get_title() == "widths 8, 16, 24"
    res9 = FIGURES["fig09"].build(runs)
    assert [a.get_title().split(":")[0] for a in res9.figure.axes] == ["width 8", "width 16"]
    assert set(res9.data["flow_rates"]["width"].values) == {8.0, 16.0}
