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

pytest.importorskip("PIL")
runner = CliRunner()


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    res = runner.invoke(app, ["paper", "--smoke", "-o", str(out), "--no-progress"])
    assert res.exit_code == 0, res.output
    return out, res.output


def test_every_figure_and_the_report(smoke):
    out, text = smoke
    assert set(FIGURES) == {f"fig{n:02d}" for n in (1, 3, 4, *range(5, 19))}  # 2 is a sketch
    for key in FIGURES:
        for ext in ("png", "pdf"):
            path = out / "figures" / f"{key}.{ext}"
            assert path.stat().st_size > 1000, path
    html = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    for key in FIGURES:
        assert f"id='{key}'" in html and f"figures/{key}.png" in md
    # self-contained: every figure and the movie embedded, nothing loaded from elsewhere
    assert html.count("src='data:image/png;base64,") == len(FIGURES)
    assert html.count("src='data:image/gif;base64,") == 1
    assert not re.search(r"src='(?!data:)", html)
    # the paper's numbers with their sources, ours beside them, a verdict on every row
    assert "0.03702" in html and "Fig. 10 caption" in html and "around 0.35" in html
    rows = re.findall(r"^\| \[Fig\. \d+\]", md, flags=re.M)
    assert len(rows) >= len(FIGURES)
    assert "failed" not in text
    assert len(list((out / "data").glob("fig*.nc"))) >= len(FIGURES) - 2


def test_second_call_reuses_every_run(smoke):
    out, _ = smoke
    res = runner.invoke(app, ["paper", "--smoke", "-o", str(out), "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "0 run files made" in res.output
    assert re.search(r"made, [1-9]\d* reused", res.output)
    # a run lost (a call killed before it finished): only that one is made again
    victim = sorted((out / "runs" / "smoke" / "channels").glob("*seed0.nc"))[0]
    victim.unlink()
    res = runner.invoke(app, ["paper", "--smoke", "-o", str(out), "--no-progress"])
    assert res.exit_code == 0 and "1 run files made" in res.output, res.output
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
    # Fig. 8: make the wide channel the intermittent one
    v8 = FIGURES["fig08"].build(runs).verdicts[0]
    chans = dict(runs.channels)
    key = (24, 0.48)
    d = chans[key].copy()
    m = d["max_velocity"].values
    d["max_velocity"] = d["max_velocity"].copy(data=m.mean() + 50 * (m - m.mean()))
    chans[key] = d
    v8b = FIGURES["fig08"].build(dataclasses.replace(runs, channels=chans)).verdicts[0]
    assert v8.verdict == "agrees" and v8b.verdict == "differs"


def test_wall_noise_pages_are_computed(smoke):
    """Figs. 17-18 come from wall-noise runs (centre walls, a third of the wall blocks as
    sources): their verdicts are computed, not 'not comparable'."""
    out, _ = smoke
    md = (out / "report.md").read_text()
    for key in ("fig17", "fig18"):
        part = md.split(f"<a id='{key}'>")[1].split("## Fig.")[0]
        assert "not comparable" not in part and ("agrees" in part or "differs" in part)
    runs = sorted((out / "runs" / "smoke" / "noise").glob("*.nc"))
    assert runs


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
    assert set(f.channels) == {6, 10, 12, 16, 24} and f.channels[12] == (
        0.20, 0.28, 0.36, 0.48, 0.60, 0.72)  # Fig. 10's wall stresses
    assert np.all(np.isin([0.75, 1.0, 1.25, 1.52], f.channels[16]))  # Fig. 9's


def test_wall_noise_builders(smoke):
    """Figs. 17-18 draw and judge noise runs when there are some (here: stand-ins made from
    the width-24 channel, its fluctuations scaled)."""
    out, _ = smoke
    runs = make_runs("smoke", out / "runs" / "smoke", progress=False)
    ref = runs.channel(24, 0.48)
    for scale, verdict in ((2.0, "agrees"), (0.5, "differs")):
        noisy = ref.copy()
        noisy["shear_rate_fluctuation"] = ref["shear_rate_fluctuation"] * scale
        fake = dataclasses.replace(runs, noise={0.48: noisy, 1.0: runs.channel(16, 0.72)},
                                   noise_reference=ref)
        v18 = FIGURES["fig18"].build(fake).verdicts[0]
        assert v18.verdict == verdict and f"{scale:.3g}" in v18.ours
        res17 = FIGURES["fig17"].build(fake)
        assert res17.verdicts[0].verdict in ("agrees", "differs") and res17.data
