"""The paper in one command: every figure, the Datasets behind them, a report with verdicts.

:func:`build_paper` makes (or reuses) the runs of one size (:mod:`.cases`), draws every figure
of the registry (:mod:`.figures`), writes ``DIR/figures/figNN.png`` and ``.pdf``,
``DIR/data/figNN-<name>.nc``, a short movie of a channel run (``DIR/figures/channel.gif``),
a last section beyond the paper (the wide-gap Couette cell, :mod:`.beyond`:
``DIR/figures/beyond-*.png``) and the report ``DIR/report.html`` and ``DIR/report.md``
(:mod:`.report`)::

    from epmflow.paper import build_paper
    result = build_paper("paper-quick", "quick")

``epmflow paper --quick -o DIR`` is the command line (docs/paper.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from .cases import SIZES, PaperRuns, PaperSize, make_runs, run_files
from .figures import FIGURES, FigureResult, PaperFigure, Verdict

__all__ = ["build_paper", "PaperResult", "SIZES", "PaperSize", "PaperRuns", "FIGURES",
           "PaperFigure", "FigureResult", "Verdict", "make_runs",
           "build_figures", "build_beyond"]


@dataclass
class PaperResult:
    """What :func:`build_paper` wrote and did."""

    directory: Path
    html: Path
    markdown: Path
    figures: dict[str, Path]
    verdicts: dict[str, list[Verdict]]
    runs_new: int
    runs_reused: int
    wall_seconds: float
    failed: dict[str, str] = field(default_factory=dict)


def build_figures(runs: PaperRuns, directory: str | Path, keys=None) -> tuple[list[dict],
                                                                             dict[str, str]]:
    """Draw the figures ``keys`` (default: all of :data:`FIGURES`) from ``runs`` and write
    their PNG, PDF and Datasets in ``directory``. Returns the report entries and the figures
    that failed (key: one-line error; such a figure gets a page saying so)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io import atomic_path, first_line, write_dataset

    directory = Path(directory)
    (directory / "figures").mkdir(parents=True, exist_ok=True)
    (directory / "data").mkdir(parents=True, exist_ok=True)
    entries, failed = [], {}
    for key in keys or FIGURES:
        spec = FIGURES[key]
        try:
            res = spec.build(runs)
        except Exception as err:  # one figure's failure is reported, the others are made
            failed[key] = f"{type(err).__name__}: {first_line(err)}"
            fig, ax = plt.subplots(figsize=(6, 1.5))
            ax.axis("off")
            ax.text(0.5, 0.5, f"failed: {failed[key]}", ha="center", va="center", wrap=True)
            res = FigureResult(fig, {}, [Verdict(spec.title, "", "", "n/a", "not comparable",
                                                 f"the figure failed: {failed[key]}")])
        png, pdf = directory / "figures" / f"{key}.png", directory / "figures" / f"{key}.pdf"
        for path, kw in ((png, {"dpi": 110}), (pdf, {})):
            with atomic_path(path) as tmp:
                res.figure.savefig(tmp, format=path.suffix[1:], **kw)
        plt.close(res.figure)
        data = [write_dataset(ds, directory / "data" / f"{key}-{name}.nc")
                for name, ds in res.data.items()]
        entries.append({"key": key, "title": spec.title, "caption": spec.caption, "png": png,
                        "pdf": pdf, "data": data, "verdicts": res.verdicts, "note": res.note})
    return entries, failed


def build_beyond(runs: PaperRuns, directory: str | Path, failed: dict[str, str]) -> list[dict]:
    """The figures beyond the paper (the Couette cell, :mod:`.beyond`) into
    ``directory/figures/beyond-*.png`` and ``.pdf``; its report entries (none when the runs
    have no cell). A failure is recorded in ``failed`` under ``"beyond"``."""
    from ..io import first_line

    if runs.cell is None:
        return []
    from .beyond import cell_figures

    try:
        entries, numbers = cell_figures(runs.cell, runs.flowcurve,
                                        Path(directory) / "figures", prefix="beyond-")
    except Exception as err:  # (the paper's own figures stand without it)
        failed["beyond"] = f"{type(err).__name__}: {first_line(err)}"
        return []
    from ..io import write_dataset

    data = write_dataset(numbers, Path(directory) / "data" / "beyond-couette_cell.nc")
    for e in entries:
        e["data"] = [data]
    return entries


def build_paper(directory: str | Path, size: str | PaperSize = "quick", client=None,
                progress: bool = True, command: str | None = None) -> PaperResult:
    """Make (or reuse) the runs of ``size`` and write every figure and the report.

    Parameters
    ----------
    directory
        Output folder: ``runs/<size>/`` (the runs, reused by a second call; a killed call
        resumes), ``figures/``, ``data/``, ``report.html``, ``report.md``.
    size
        ``"smoke"``, ``"quick"``, ``"full"`` (:data:`SIZES`) or a :class:`PaperSize`.
    client
        A ``dask.distributed.Client`` for the runs, or ``None`` (here, one at a time).
    command
        The command line quoted in the report (default: this process's).
    """
    from .. import __version__
    from ..plotting.movie import animate_run
    from .report import write_report

    t0 = time.perf_counter()
    size = SIZES[size] if isinstance(size, str) else size
    directory = Path(directory)
    folder = directory / "runs" / size.name
    before = run_files(folder) if folder.exists() else set()
    runs = make_runs(size, folder, client=client, progress=progress)
    after = run_files(folder)
    entries, failed = build_figures(runs, directory)
    beyond = build_beyond(runs, directory, failed)
    movie = None
    if runs.movie is not None:
        movie = directory / "figures" / "channel.gif"
        if not movie.exists() or movie.stat().st_mtime < Path(runs.movie).stat().st_mtime:
            from ..io import open_dataset

            with open_dataset(runs.movie) as ds:
                animate_run(ds, movie, fps=8, max_frames=40, dpi=64, progress=progress)
    wall = time.perf_counter() - t0
    meta = {"size": size.name,
            "command": command or f"build_paper({str(directory)!r}, {size.name!r})",
            "wall_seconds": wall, "runs_new": len(after - before),
            "runs_reused": len(after & before),
            "versions": f"epmflow {__version__}"}
    html, md = write_report(directory, entries, meta, movie=movie, beyond=beyond)
    return PaperResult(directory, html, md, {e["key"]: e["png"] for e in entries},
                       {e["key"]: e["verdicts"] for e in entries}, meta["runs_new"],
                       meta["runs_reused"], wall, failed)
