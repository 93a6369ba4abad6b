"""The runs behind the paper's figures, in three sizes, and the code that makes (or reuses) them.

Every run goes through the sweep machinery (:func:`epmflow.sweep.run_points`,
:func:`epmflow.sweep.run_sweep`) into ``DIR/runs/<size>/<group>/``: a finished run is a file
there and is reused, an unfinished one resumes from its checkpoint, so a killed ``epmflow
paper`` continues where it stopped. The single-event responses (Figs. 1, 3, 4) are
propagator columns, computed in a second, and are not runs.

Sizes (:data:`SIZES`): ``smoke`` (every figure from tiny runs, the test suite), ``quick`` (small
lattices and short runs: the whole report in minutes on two cores) and ``full`` (the sizes and
lengths of the documented results, docs/cooperativity.md: ``lx = 128``, 3000 tau per channel,
four seeds per flow-curve rate; meant for a cluster).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import xarray as xr

__all__ = ["PaperSize", "PaperRuns", "SIZES", "PAPER_CHANNELS", "NOISE_STRESSES",
           "make_runs", "run_files"]

#: the wall stresses of the paper's channel figures, by width (Figs. 6-16, docs/cooperativity.md)
PAPER_CHANNELS = {
    6: (0.36, 0.48, 0.60, 0.72),
    8: (0.36, 0.48, 0.60, 0.72, 0.75, 1.0, 1.25, 1.52),  # Fig. 9's width, Fig. 15's
    10: (0.36, 0.48, 0.60, 0.72),
    12: (0.20, 0.28, 0.36, 0.48, 0.60, 0.72),
    16: (0.36, 0.48, 0.60, 0.72, 0.75, 1.0, 1.25, 1.52),
    24: (0.20, 0.36, 0.40, 0.48, 0.50, 0.60, 0.72),
}
#: Figs. 17 and 18: width 24, walls at the centres of inert rows, a third of the wall blocks
#: releasing a plastic stress rate 4.5 (section "Fictitious plastic events along the wall")
NOISE_STRESSES = (0.36, 0.48, 0.8, 1.0, 1.1)
NOISE_WIDTH = 24
NOISE_FRACTION = 1.0 / 3.0
NOISE_AMPLITUDE = 4.5
NOISE_REFERENCE = 0.48  # Fig. 18's comparison: the same channel without noise at this sigma_w
#: Fig. 3: the wall kernels and refinements its near-wall relaxation is shown for
WALL_KERNELS = ("continuum", "lattice")
WALL_REFINES = (1, 2, 4)


@dataclass(frozen=True)
class PaperSize:
    """How large and long the runs of one size are.

    ``channels`` maps a channel width to its wall stresses; ``lx``, ``t_end`` and
    ``transient`` apply to every channel run (``record_interval`` 1 tau). The flow curve has
    an ``fc_n x fc_n`` lattice, ``fc_rates``, ``fc_seeds`` runs per rate and, when
    ``fc_strain_total`` is set, shorter runs than ``[flowcurve]``'s defaults. The responses
    use an ``response_n`` lattice. The movie is a channel of ``movie_width`` with
    snapshots every ``movie_interval`` until ``movie_t_end``."""

    name: str
    channels: dict[int, tuple[float, ...]]
    lx: int
    t_end: float
    transient: float
    fc_n: int
    fc_rates: tuple[float, ...]
    fc_seeds: int
    fc_strain_total: float | None = None
    fc_strain_transient: float | None = None
    fc_min_duration: float | None = None
    response_n: int = 64
    movie_width: int = 16
    movie_lx: int = 64
    movie_t_end: float = 60.0
    movie_interval: float = 1.0
    noise: tuple[float, ...] = NOISE_STRESSES
    noise_width: int = NOISE_WIDTH
    cell: str | None = None  # beyond the paper: the Couette cell's size (.beyond.CELL_SIZES)

    def channel_points(self) -> list[tuple[int, float]]:
        """Every (width, wall stress) channel run, in a fixed order."""
        return [(w, s) for w in sorted(self.channels) for s in self.channels[w]]


_PAPER_RATES = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0)

SIZES: dict[str, PaperSize] = {
    "smoke": PaperSize(
        "smoke", {6: (0.48, 0.72), 8: (0.48, 1.0), 10: (0.48,), 12: (0.36, 0.60, 0.72),
                  16: (0.48, 0.72), 24: (0.48,)},
        lx=16, t_end=40.0, transient=10.0, fc_n=8, fc_rates=(0.03, 0.1, 0.3, 1.0), fc_seeds=1,
        fc_strain_total=1.0, fc_strain_transient=0.3, fc_min_duration=10.0, response_n=16,
        movie_width=6, movie_lx=16, movie_t_end=6.0, movie_interval=1.0, noise=(0.48, 1.0),
        noise_width=8, cell="smoke"),
    "quick": PaperSize(
        "quick", PAPER_CHANNELS, lx=64, t_end=1000.0, transient=150.0, fc_n=32,
        fc_rates=_PAPER_RATES, fc_seeds=1, fc_strain_total=4.0, fc_strain_transient=1.5,
        fc_min_duration=100.0, response_n=64, movie_width=16, movie_lx=64, movie_t_end=120.0,
        movie_interval=1.0, cell="quick"),
    "full": PaperSize(
        "full", PAPER_CHANNELS, lx=128, t_end=3000.0, transient=300.0, fc_n=32,
        fc_rates=_PAPER_RATES + (3.0,), fc_seeds=4, response_n=64, movie_width=16,
        movie_lx=128, movie_t_end=300.0, movie_interval=1.0, cell="full"),
}


@dataclass
class PaperRuns:
    """The Datasets the figures are made from.

    ``channels``: ``(width, wall_stress) -> run``; ``flowcurve``: the simple-shear flow
    curve (no convection, the paper's); ``responses``: ``"periodic"``, ``"channel"`` (single
    events), ``"wall_profile"`` (the default kernel, refine 2) and
    ``"wall_profile_<kernel>_r<refine>"`` (Fig. 3: :data:`WALL_KERNELS` x
    :data:`WALL_REFINES`); ``movie``: the path of the channel run with snapshots;
    ``noise``: ``wall_stress -> run`` of Figs. 17-18, empty when this build has no wall
    noise; ``noise_reference``: the same channel (centre walls) at sigma_w 0.48 without noise,
    what Fig. 18 compares with."""

    size: PaperSize
    channels: dict[tuple[int, float], xr.Dataset]
    flowcurve: xr.Dataset
    responses: dict[str, xr.Dataset]
    movie: Path | None = None
    noise: dict[float, xr.Dataset] = field(default_factory=dict)
    noise_reference: xr.Dataset | None = None
    cell: object | None = None  # beyond the paper: .beyond.CellRuns, or None

    def channel(self, width: int, wall_stress: float) -> xr.Dataset:
        """The run at ``(width, wall_stress)``; KeyError if this size has none."""
        return self.channels[(width, round(float(wall_stress), 6))]

    def widths(self) -> list[int]:
        return sorted({w for w, _ in self.channels})

    def stresses(self, width: int) -> list[float]:
        return sorted(s for w, s in self.channels if w == width)


def _channel_base(size: PaperSize):
    from ..config import default_config

    return default_config("channel").replace(
        lattice={"lx": size.lx},
        run={"t_end": size.t_end, "record_interval": 1.0, "progress": False},
        channel={"transient": size.transient})


def _flowcurve(size: PaperSize, folder: Path, client, progress: bool) -> xr.Dataset:
    from ..analysis.flowcurve import run_flow_curve
    from ..config import default_config
    from ..io import open_dataset, write_dataset

    path = folder / "flowcurve.nc"
    if path.exists():
        return open_dataset(path)
    cfg = default_config().replace(lattice={"lx": size.fc_n, "ly": size.fc_n})
    short = {k: v for k, v in (("strain_total", size.fc_strain_total),
                               ("strain_transient", size.fc_strain_transient),
                               ("min_duration", size.fc_min_duration)) if v is not None}
    if short:
        cfg = cfg.replace(flowcurve=short)
    ds = run_flow_curve(cfg, rates=list(size.fc_rates), seeds=size.fc_seeds, client=client,
                        progress=progress, folder=folder / "flowcurve-runs")
    write_dataset(ds, path)
    return ds


def _responses(size: PaperSize, folder: Path) -> dict[str, xr.Dataset]:
    from ..analysis.response import single_event_response, wall_self_response_profile
    from ..io import open_dataset, write_dataset

    n = size.response_n
    makers = {
        "periodic": lambda: single_event_response("periodic", n, n),
        "channel": lambda: single_event_response("channel", n, n // 2),
        "wall_profile": lambda: wall_self_response_profile(n, n // 2),
    }
    for kernel in WALL_KERNELS:  # Fig. 3: the number belongs to the discretisation
        for refine in WALL_REFINES:
            makers[f"wall_profile_{kernel}_r{refine}"] = (
                lambda k=kernel, r=refine: wall_self_response_profile(n, n // 2, refine=r,
                                                                      wall_kernel=k))
    out = {}
    for name, make in makers.items():
        path = folder / f"response-{name}.nc"
        if not path.exists():
            write_dataset(make(), path)
        out[name] = open_dataset(path)
    return out


def _movie(size: PaperSize, folder: Path, client, progress: bool) -> Path:
    from ..sweep import make_sweep, run_sweep

    base = _channel_base(size).replace(
        lattice={"lx": size.movie_lx, "ly": size.movie_width},
        run={"t_end": size.movie_t_end, "record_interval": size.movie_interval,
             "snapshots": True},
        channel={"transient": min(size.transient, size.movie_t_end / 2)})
    sweep = make_sweep(base, {}, folder / "movie", fft_threads=0)
    result = run_sweep(sweep, client=client, workers=1 if client is None else None,
                       progress=progress)
    if result.failed:
        raise RuntimeError(f"the movie run failed: {next(iter(result.failed.values()))}")
    return sweep.runs[0].output


def _noise(size: PaperSize, folder: Path, client, progress: bool):
    """The wall-noise runs (Figs. 17, 18) and the same channel at 0.48 without noise."""
    from ..sweep import run_points

    base = _channel_base(size).replace(
        lattice={"ly": size.noise_width + 1},  # width noise_width between the walls
        channel={"walls": "centre", "noise_amplitude": NOISE_AMPLITUDE})
    cases = [(s, NOISE_FRACTION) for s in size.noise] + [(NOISE_REFERENCE, 0.0)]
    points = [{"loading": {"wall_stress": s}, "channel": {"noise_fraction": f}}
              for s, f in cases]
    runs = run_points(base, points, 1, client=client, progress=progress, desc="wall noise",
                      folder=folder / "noise")
    return {round(s, 6): ds for s, ds in zip(size.noise, runs[:-1], strict=True)}, runs[-1]


def run_files(folder: Path) -> set[Path]:
    """The finished run files under ``folder`` (not checkpoints): what a second call reuses."""
    return {p for p in Path(folder).rglob("*.nc") if not p.name.endswith(".ckpt.nc")}


def make_runs(size: PaperSize | str, folder: str | Path, client=None,
              progress: bool = True) -> PaperRuns:
    """Make (or reuse) every run of ``size`` in ``folder`` and open them.

    Parameters
    ----------
    size
        A :class:`PaperSize` or the name of one in :data:`SIZES`.
    folder
        Where the runs live (``DIR/runs/<size>`` for ``epmflow paper``).
    client
        A ``dask.distributed.Client`` (a LocalCluster or a cluster's scheduler) or ``None``
        to run them here, one after the other.
    """
    from ..sweep import run_points

    size = SIZES[size] if isinstance(size, str) else size
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    responses = _responses(size, folder)
    flowcurve = _flowcurve(size, folder, client, progress)
    pts = size.channel_points()
    done = run_points(_channel_base(size),
                      [{"lattice": {"ly": w}, "loading": {"wall_stress": s}} for w, s in pts],
                      1, client=client, progress=progress, desc="channels",
                      folder=folder / "channels")
    channels = {(w, round(s, 6)): ds for (w, s), ds in zip(pts, done, strict=True)}
    movie = _movie(size, folder, client, progress)
    noise, reference = _noise(size, folder, client, progress)
    cell = None
    if size.cell is not None:
        from .beyond import make_cell_runs

        cell = make_cell_runs(size.cell, folder / "cell", client=client, progress=progress)
    return PaperRuns(size, channels, flowcurve, responses, movie, noise, reference, cell)
