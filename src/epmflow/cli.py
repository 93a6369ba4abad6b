"""Command line: a thin layer over the Python API (``epmflow --help``).

Bad input (an invalid configuration, an unknown option value) prints one line
``error: <field>: <what is wrong>`` and exits with status 2 before any file is written:
a TOML file that is not UTF-8 or not TOML, a field out of range, a table of the wrong type,
an option the run's protocol would ignore (``loading.grad_p`` or a ``[channel]`` table in
simple shear, ``--wall-stress`` next to ``loading.grad_p``; see ``epmflow.config``), a
protocol ``epmflow channel`` does not run (it runs ``channel`` and ``couette``), centre walls
with an odd refine, ``run.backend = "gpu"`` without CuPy and a CUDA device or for a protocol
the GPU path does not support, ``epmflow plot -o`` with an extension matplotlib cannot write
(the error lists the ones it can; missing folders of ``-o`` are created, as for netCDF
outputs). tests/test_bad_input.py holds them as a table. ``--progress/--no-progress``
default to ``run.progress``.
Ctrl-C during a run writes the checkpoint and the data recorded so far, then exits with 130;
SIGTERM (a batch system's time limit) and SIGUSR1 do the same and exit with 143 and 138
(128 + the signal); a stop at ``run.wall_time`` exits with 75 (EX_TEMPFAIL: run
``epmflow resume`` to continue). Ctrl-C before a run's first step (imports, compiling,
planning; or while its output is written) prints one line ``interrupted (SIGINT) ...`` and
exits with 130 (in the first few tens of milliseconds, before Python has imported this
module, it is Python's own traceback). A finished run exits with 0.

Outputs (docs/reliability.md, "one output rule"): every command that writes checks its
outputs before any compute with :func:`epmflow.io.check_output`: an existing file is replaced
only with ``--overwrite``; an input of the command or a file of a sweep's folder never. A run
claims its output and checkpoint while it runs (:class:`epmflow.io.OutputLock`): a second run
on the same path is refused at once.

Exit statuses of ``run``, ``channel`` and ``resume`` (docs/reliability.md): 0 finished; 2
bad input or a path, checkpoint or existing result refused before any compute (``--overwrite``
replaces an existing output or checkpoint); 3 the run diverged (NaN or runaway stress; the
data so far is written, the last good state is the checkpoint); 74 the output could not be
written (full disk; the checkpoint is kept); 75 stopped by ``run.wall_time``; 128 + N
stopped by signal N (130 SIGINT, 143 SIGTERM, 138 SIGUSR1).
"""

from __future__ import annotations

import sys

try:
    import contextlib
    import signal
    import threading
    import time
    from pathlib import Path
    from typing import Annotated

    import typer
except KeyboardInterrupt:  # Ctrl-C while the command starts: one line, no traceback
    sys.stderr.write("interrupted (SIGINT) during start-up: nothing was run\n")
    raise SystemExit(130) from None

EXIT_WALL_TIME = 75  # EX_TEMPFAIL: stopped by run.wall_time, resumable
EXIT_DIVERGED = 3  # the divergence guard stopped the run (NaN or runaway stress)
EXIT_WRITE_FAILED = 74  # EX_IOERR: the output could not be written (full disk, quota)

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  rich_markup_mode=None,
                  help="Elastoplastic lattice model of soft amorphous solids "
                       "(Nicolas & Barrat, Soft Matter 2013).")

ConfigArg = Annotated[Path | None, typer.Argument(
    help="TOML configuration; omitted: the embedded default (simple shear, paper's "
         "parameters).", show_default=False)]
ChannelConfigArg = Annotated[Path | None, typer.Argument(
    help="TOML configuration; omitted: the embedded channel job (pressure-driven flow "
         "between no-slip walls, width 16, wall stress 0.48, paper's parameters).",
    show_default=False)]
SetOpt = Annotated[list[str] | None, typer.Option(
    "--set", "-s", help="Override a field, e.g. --set lattice.lx=32, or a nested table's by its "
                        "dotted path, e.g. --set material.rows.sigma_y=[1.2,1,1] (repeatable; "
                        "values in TOML syntax).", show_default=False)]
OutOpt = Annotated[Path | None, typer.Option("--output", "-o", help="Output netCDF file.",
                                             show_default=False)]
ProgressOpt = Annotated[bool | None, typer.Option(
    "--progress/--no-progress", help="Show a progress bar (default: run.progress).",
    show_default=False)]
ProgressOnOpt = Annotated[bool, typer.Option(
    "--progress/--no-progress", help="Show a progress bar (default: on).", show_default=False)]


def _version(value: bool) -> None:
    if value:
        from importlib import metadata

        from . import __version__

        try:
            version = metadata.version("epmflow")
        except metadata.PackageNotFoundError:  # (sources on the path, not installed)
            version = __version__
        typer.echo(f"epmflow {version}")
        raise typer.Exit()


_NO_KERNELS = frozenset({"plot", "animate", "config"})
"""Commands that never step a lattice (no compiled kernels: numba is not even imported)."""
_NOTICE = None  # (the compiling notice, installed once per process)


def _compiling_notice() -> None:
    """One line on stderr as numba starts compiling (above a progress bar, if one is shown:
    the bar stays at 0 % while it compiles)."""
    from tqdm import tqdm

    from .dynamics import COMPILING_MESSAGE

    tqdm.write(COMPILING_MESSAGE, file=sys.stderr)


@app.callback()
def _main(ctx: typer.Context, version: Annotated[bool, typer.Option(
        "--version", callback=_version, is_eager=True,
        help="Print the package's version and exit.")] = False) -> None:
    """Elastoplastic lattice model of soft amorphous solids (Nicolas & Barrat, Soft Matter
    2013). Every command takes --help; cite it with CITATION.cff."""
    global _NOTICE
    if ctx.invoked_subcommand not in _NO_KERNELS and _NOTICE is None:
        with _sigint_held():  # (numba's import: see _sigint_held)
            from .dynamics import notify_compiling

        _NOTICE = notify_compiling(_compiling_notice)


@contextlib.contextmanager
def _sigint_held():
    """Ctrl-C held back until the block ends, then raised there as KeyboardInterrupt (one
    line, exit 130: :func:`main`). For imports of compiled extensions that cannot be
    interrupted cleanly: numba's ``_dispatcher``, interrupted while it imports
    ``numba._devicearray``, prints the KeyboardInterrupt's traceback itself and raises an
    ImportError that no longer says why (seen in CI). Imports take about a second, so the
    hold is not felt. Where SIGINT is not Python's own handler (ignored, or another handler:
    a test runner's) or off the main thread, nothing changes. (A run's own handler,
    :class:`epmflow.simulation._SigintFlag`, needs a simulation, and importing that module
    imports numba: the very import held here.)"""
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield
        return
    held = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if held:
        raise KeyboardInterrupt


def _fail(message: str, code: int = 2):
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def _check_outputs(outputs, overwrite: bool = False, inputs=(), exists_rule: bool = True):
    """The one output rule (:func:`epmflow.io.check_output`) for each of ``outputs``
    (``{role: path}`` or a path), before any compute: one line and exit 2 if refused."""
    from .io import OutputPathError, check_output

    if not isinstance(outputs, dict):
        outputs = {"output": outputs}
    try:
        return [check_output(p, overwrite, inputs, role, exists_rule)
                for role, p in outputs.items()]
    except OutputPathError as err:
        _fail(str(err))


def _config_inputs(config: Path | None, cfg) -> list:
    """The files a run reads: its configuration, ``material.sites`` and
    ``startup.initial_state``."""
    return [config, cfg.material.sites or None, cfg.startup.initial_state or None]


def _load(config: Path | None, overrides: list[str] | None):
    from .config import ConfigError, load_config

    try:
        return load_config(config, overrides)
    except ConfigError as err:
        _fail(str(err))


def _default_output(config: Path | None, suffix: str) -> Path:
    return Path(f"{config.stem if config else 'epmflow'}{suffix}")


def _summary(ds, wall: float) -> str:
    a = ds.attrs
    steps = int(a.get("steps_this_call", 0))
    n_sites = ds.sizes.get("x", 0) * ds.sizes.get("y", 0)
    lines = [f"{a.get('protocol_description', a.get('protocol'))} on {ds.sizes.get('x')} x "
             f"{ds.sizes.get('y')} blocks (refine {a.get('propagator_refine')}), "
             f"dt = {a.get('dt')}",
             f"{_stop_words(a)} at t = {a.get('time_final'):.6g} tau, strain "
             f"{a.get('strain_final'):.4g}, after {steps} steps in {wall:.1f} s "
             f"({steps * n_sites / max(wall, 1e-9):.3g} block updates/s)"]
    if a.get("protocol") == "channel":
        if "velocity_mean" in ds and float(a.get("profile_steps", 0)) > 0:
            v = abs(ds.velocity_mean.values)
            pf = ds.line_plastic_fraction.values
            lines.append(f"after t = {a.get('profile_start_time'):g}: max |v| = {v.max():.4g} "
                         f"a/tau (time mean), wall/centre plastic fraction = {pf[0]:.3g} / "
                         f"{pf[pf.size // 2]:.3g}, centre shear-rate fluctuation = "
                         f"{float(ds.shear_rate_fluctuation[pf.size // 2]):.3g}")
        else:
            lines.append("the run ended before channel.transient: no time-averaged profiles")
    elif a.get("protocol") in _PROTOCOL_SUMMARIES and ds.sizes.get("time", 0) >= 2:
        lines.append(_protocol_summary(ds))
    elif ds.sizes.get("time", 0) >= 2 and "mean_stress_xy" in ds:
        tail = ds.isel(time=slice(ds.sizes["time"] // 2, None))
        lines.append(f"second half: <sigma_xy> = {float(tail.mean_stress_xy.mean()):.4f}, "
                     f"plastic fraction = {float(tail.plastic_fraction.mean()):.4f}, "
                     f"shear rate = {float(tail.shear_rate.mean()):.4g}")
    return "\n".join(lines)


_STOP_WORDS = {"t_end": "reached run.t_end", "max_steps": "reached the step limit",
               "wall_time": "stopped by run.wall_time", "diverged": "diverged",
               "error": "stopped by an error"}


def _stop_words(attrs) -> str:
    """The run's stop reason in words ("interrupted by SIGINT", "reached run.t_end")."""
    reason = attrs.get("stop_reason")
    if reason == "interrupted":
        return f"interrupted by {attrs.get('stop_signal', 'SIGINT')}"
    return _STOP_WORDS.get(reason, f"stopped ({reason})")


def _pm(value, err, fmt: str = ".4g") -> str:
    """``value +- err``, or ``value`` alone when the error is not finite (too few samples)."""
    import math

    text = format(float(value), fmt)
    return f"{text} +- {float(err):.2g}" if math.isfinite(float(err)) else text


def _oscillatory_line(ds) -> str:
    from .analysis.oscillatory import oscillatory_moduli

    m = oscillatory_moduli(ds)
    return (f"G' = {_pm(m.storage_modulus, m.storage_modulus_sem)}, "
            f"G'' = {_pm(m.loss_modulus, m.loss_modulus_sem)} sigma_y "
            f"(first harmonic, {int(m.n_cycles)} cycles at strain amplitude "
            f"{ds.attrs.get('strain_amplitude'):g}), phase angle "
            f"{float(m.phase_angle):.1f} deg")


def _startup_line(ds) -> str:
    from .analysis.transients import startup_overshoot

    o = startup_overshoot(ds)
    return (f"stress overshoot: peak {float(o.peak_stress):.4f} at strain "
            f"{float(o.peak_strain):.3g}, steady {_pm(o.steady_stress, o.steady_stress_sem, '.4f')}"
            f" sigma_y, overshoot peak/steady - 1 = "
            f"{float(o.overshoot):.3f}")


def _relaxation_line(ds) -> str:
    from .analysis.transients import relaxation_analysis

    r = relaxation_analysis(ds)
    return (f"after cessation: stress {float(r.stress_before):.4f} -> residual "
            f"{_pm(r.residual_stress, r.residual_stress_sem, '.4f')} sigma_y, "
            f"half time {float(r.half_time):.4g} tau")


def _creep_line(ds) -> str:
    from .analysis.transients import creep_analysis

    c = creep_analysis(ds)
    fate = (f"flows (fluidised at t = {float(c.fluidisation_time):.4g} tau)"
            if bool(c.flowing) else "arrested")
    return (f"creep at stress {ds.attrs.get('shear_stress'):g}: {fate}, final shear rate "
            f"{_pm(c.final_rate, c.final_rate_sem)} 1/tau, final strain "
            f"{float(c.final_strain):.4g}")


_PROTOCOL_SUMMARIES = {"oscillatory": _oscillatory_line, "startup": _startup_line,
                       "relaxation": _relaxation_line, "shear_stress": _creep_line}


def _protocol_summary(ds) -> str:
    """One line of what the protocol's analysis gives (moduli, overshoot, residual stress,
    creep fate), or why it cannot be computed (a run too short for it)."""
    protocol = ds.attrs.get("protocol")
    try:
        return _PROTOCOL_SUMMARIES[protocol](ds)
    except (ValueError, KeyError, IndexError) as err:
        return f"no {protocol} analysis: {err}"


def _run_and_report(fn, output: Path, checkpoint: Path, inputs=(),
                    checkpoint_inputs=None, remove_finished: bool = False) -> None:
    from .api import DivergenceError, EmptyRunError
    from .checkpoints import CheckpointError
    from .io import OutputPathError, OutputWriteError, check_output_paths

    _check_outputs({"output": output}, inputs=inputs, exists_rule=False)
    _check_outputs({"checkpoint": checkpoint},
                   inputs=inputs if checkpoint_inputs is None else checkpoint_inputs,
                   exists_rule=False)
    try:
        check_output_paths(output, checkpoint, inputs)
    except OutputPathError as err:
        _fail(str(err))
    from .config import ConfigError

    t0 = time.perf_counter()
    try:
        ds = fn(output)
    except (EmptyRunError, OutputPathError, CheckpointError, ConfigError) as err:  # (before
        # the first step: a result not to replace, a damaged checkpoint, a backend missing)
        _fail(str(err))
    except DivergenceError as err:
        _fail(f"{err} (data so far in {output})", EXIT_DIVERGED)
    except OutputWriteError as err:
        if checkpoint.exists():
            _fail(f"{err}; the checkpoint {checkpoint} is resumable once there is space",
                  EXIT_WRITE_FAILED)
        _fail(f"{err}; no checkpoint could be written either: nothing to resume",
              EXIT_WRITE_FAILED)
    wall = time.perf_counter() - t0
    typer.echo(_summary(ds, wall))
    reason = ds.attrs.get("stop_reason")
    if remove_finished and reason in ("t_end", "max_steps"):
        from .checkpoints import remove_checkpoint

        remove_checkpoint(checkpoint)  # (a finished run: its data is the output)
        typer.echo(f"wrote {output} (the run finished: no checkpoint kept; "
                   "--keep-checkpoint keeps one to extend it with epmflow resume)")
    else:
        typer.echo(f"wrote {output} (checkpoint {checkpoint})")
    if ds.attrs.get("checkpoint_failures"):
        typer.echo(f"warning: {ds.attrs['checkpoint_failures']} checkpoint(s) could not be "
                   "written (see above)", err=True)
    if reason == "interrupted":
        name = ds.attrs.get("stop_signal", "SIGINT")
        typer.echo(f"interrupted ({name}): continue with `epmflow resume {checkpoint}`",
                   err=True)
        raise typer.Exit(128 + int(getattr(signal, name, signal.SIGINT)))
    if reason == "wall_time":
        typer.echo(f"stopped by run.wall_time: continue with `epmflow resume {checkpoint}`",
                   err=True)
        raise typer.Exit(EXIT_WALL_TIME)


KeepCheckpointOpt = Annotated[bool, typer.Option(
    "--keep-checkpoint", help="Keep the checkpoint of a run that finishes (to extend it with "
                              "epmflow resume --t-end); without it a finished run removes "
                              "its default checkpoint (a stopped one always keeps it; "
                              "--checkpoint PATH keeps it too).")]
OverwriteOpt = Annotated[bool, typer.Option(
    "--overwrite", help="Replace an existing output or checkpoint (without it, a run that "
                        "would replace one is refused before it starts).")]


ReplaceOpt = Annotated[bool, typer.Option(
    "--overwrite", help="Replace existing output files (never an input of the command, nor "
                        "a file of a sweep's folder); without it, a command that would "
                        "replace one is refused before it starts.")]


@app.command()
def run(config: ConfigArg = None, output: OutOpt = None, set_: SetOpt = None,
        checkpoint: Annotated[Path | None, typer.Option(
            help="Checkpoint file (default: OUTPUT with .ckpt.nc; its data in the folder "
                 "OUTPUT.ckpt.data beside it); written every run.checkpoint_wall_interval "
                 "seconds and when stopped; a finished run removes the default one "
                 "(--keep-checkpoint), never one named here.",
            show_default=False)] = None,
        progress: ProgressOpt = None, overwrite: OverwriteOpt = False,
        keep_checkpoint: KeepCheckpointOpt = False) -> None:
    """Run one simulation (no CONFIG: the embedded default job) and print a summary."""
    from .api import simulate

    cfg = _load(config, set_)
    output = output or _default_output(config, ".nc")
    _check_outputs(output, exists_rule=False)  # (before a checkpoint name is made of it)
    keep = keep_checkpoint or checkpoint is not None
    checkpoint = checkpoint or output.with_suffix(".ckpt.nc")
    _run_and_report(lambda output: simulate(cfg, output=output, checkpoint=checkpoint,
                                            progress=progress, overwrite=overwrite,
                                            checkpoint_at_end=keep),
                    output, checkpoint, _config_inputs(config, cfg), remove_finished=not keep)


@app.command()
def channel(config: ChannelConfigArg = None, output: OutOpt = None, set_: SetOpt = None,
            wall_stress: Annotated[float | None, typer.Option(
                "--wall-stress", help="Shear stress at the walls (sigma_y).",
                show_default=False)] = None,
            width: Annotated[int | None, typer.Option(
                "--width", help="Channel width in blocks (lattice.ly).", show_default=False)
            ] = None,
            checkpoint: Annotated[Path | None, typer.Option(
                help="Checkpoint file (default: OUTPUT with .ckpt.nc).",
                show_default=False)] = None,
            progress: ProgressOpt = None, overwrite: OverwriteOpt = False,
            keep_checkpoint: KeepCheckpointOpt = False) -> None:
    """Pressure-driven flow between no-slip walls (no CONFIG: the embedded channel job)."""
    from .api import simulate
    from .config import ConfigError, default_config, load_config

    overrides = ["loading.protocol=\"channel\""] + list(set_ or [])
    if wall_stress is not None:
        overrides.append(f"loading.wall_stress={wall_stress!r}")
    if width is not None:
        overrides.append(f"lattice.ly={width}")
    try:
        cfg = load_config(config, overrides,
                          base=default_config("channel") if config is None else None)
    except ConfigError as err:
        _fail(str(err))
    from .protocols import PROTOCOLS

    walled = [name for name, cls in PROTOCOLS.items() if cls.geometry == "channel"]
    if cfg.loading.protocol not in walled:
        _fail(f"loading.protocol: the channel command runs protocol {' or '.join(walled)} "
              f"(got {cfg.loading.protocol!r}; use epmflow run)")
    if wall_stress is not None and cfg.loading.grad_p is not None:
        _fail("--wall-stress: not used when loading.grad_p is set (grad_p gives the wall "
              "stress); set one of them")
    output = output or _default_output(config, "-channel.nc")
    _check_outputs(output, exists_rule=False)  # (before a checkpoint name is made of it)
    keep = keep_checkpoint or checkpoint is not None
    checkpoint = checkpoint or output.with_suffix(".ckpt.nc")
    _run_and_report(lambda output: simulate(cfg, output=output, checkpoint=checkpoint,
                                            progress=progress, overwrite=overwrite,
                                            checkpoint_at_end=keep),
                    output, checkpoint, _config_inputs(config, cfg), remove_finished=not keep)


@app.command()
def resume(checkpoint: Annotated[Path, typer.Argument(help="Checkpoint written by a run.")],
           output: OutOpt = None,
           t_end: Annotated[float | None, typer.Option(
               "--t-end", help="New end time (default: the run's t_end).",
               show_default=False)] = None,
           progress: ProgressOpt = None, overwrite: OverwriteOpt = False) -> None:
    """Continue a run from its checkpoint; the output holds the whole run (it may replace
    the output of the same run, when it goes at least as far)."""
    from .api import resume as resume_run

    if not checkpoint.exists():
        _fail(f"{checkpoint}: no such file")
    if t_end is not None and not 0 < t_end < float("inf"):
        _fail(f"--t-end: must be a finite number > 0 (got {t_end})")
    name = checkpoint.name.removesuffix(".ckpt.nc").removesuffix(".nc")
    if output is None:
        output = checkpoint.with_name(f"{name}.nc")
        if output.resolve() == checkpoint.resolve():  # (a checkpoint named like an output)
            output = checkpoint.with_name(f"{name}-resumed.nc")
    try:
        _run_and_report(lambda output: resume_run(checkpoint, output=output, t_end=t_end,
                                                  progress=progress, overwrite=overwrite),
                        output, checkpoint, [checkpoint], checkpoint_inputs=())
    except (ValueError, KeyError) as err:
        _fail(f"{checkpoint}: {err}")


def _parse_rates(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        rates = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        _fail(f"--rates: expected comma-separated numbers (got {text!r})")
    if not rates or any(not (r > 0 and r < float("inf")) for r in rates):
        _fail(f"--rates: shear rates must be positive finite numbers (got {text!r})")
    return rates


def _flow_curve(cfg, rates, seeds, workers, progress, runs, ensemble=True):
    from .analysis.flowcurve import run_flow_curve

    if workers > 1:
        from .sweep import local_client

        with local_client(workers) as client:
            return run_flow_curve(cfg, rates, seeds, client=client, progress=progress,
                                  folder=runs)
    return run_flow_curve(cfg, rates, seeds, progress=progress, folder=runs,
                          ensemble=ensemble)


@app.command()
def flowcurve(config: ConfigArg = None, output: OutOpt = None, set_: SetOpt = None,
              rates: Annotated[str | None, typer.Option(
                  help="Comma-separated shear rates, e.g. 1e-3,1e-2,0.1 (default: "
                       "flowcurve.rates).", show_default=False)] = None,
              seeds: Annotated[int | None, typer.Option(
                  help="Independent runs per rate (default: flowcurve.seeds).",
                  show_default=False, min=1)] = None,
              workers: Annotated[int, typer.Option(
                  help="Dask worker processes (1: run here, one after the other).",
                  min=1)] = 1,
              runs: Annotated[Path | None, typer.Option(
                  help="Keep each run's file in this folder (the sweep machinery): a second "
                       "call reuses finished runs and resumes interrupted ones.",
                  show_default=False)] = None,
              ensemble: Annotated[bool, typer.Option(
                  help="Run the seeds of each rate together, as one ensemble (one batched "
                       "FFT and one compiled pass per step; without --workers, for a "
                       "periodic lattice without convection and a uniform material; "
                       "files and checkpoints stay per run). Each seed's run is its single "
                       "run, bit for bit (the same output either way); --no-ensemble: one "
                       "run after the other.")] = True,
              progress: ProgressOpt = None, overwrite: ReplaceOpt = False) -> None:
    """Steady-state flow curve at imposed shear rates, with the Herschel-Bulkley fit."""
    from .io import write_dataset
    from .sweep import SweepInterrupted

    cfg = _load(config, set_)
    progress = cfg.run.progress if progress is None else progress
    rate_list = _parse_rates(rates)
    if cfg.loading.protocol != "shear_rate":
        _fail(f"loading.protocol: the flowcurve command runs protocol shear_rate (steady "
              f"states at imposed shear rates; got {cfg.loading.protocol!r})")
    output = output or _default_output(config, "-flowcurve.nc")
    _check_outputs(output, overwrite, _config_inputs(config, cfg))
    t0 = time.perf_counter()
    try:
        ds = _flow_curve(cfg, rate_list, seeds, workers, progress, runs, ensemble)
    except SweepInterrupted as err:
        typer.echo(f"{err} (--runs {runs})", err=True)
        raise typer.Exit(128 + int(err.signum)) from None
    write_dataset(ds, output)
    typer.echo(f"{'shear_rate':>12} {'stress':>10} {'sem':>9} {'plastic':>9} steady")
    for i in range(ds.sizes["shear_rate"]):
        typer.echo(f"{float(ds.shear_rate[i]):12.4g} {float(ds.stress[i]):10.5f} "
                   f"{float(ds.stress_sem[i]):9.2g} {float(ds.plastic_fraction[i]):9.4f} "
                   f"{int(ds.steady[i].min())}")
    a = ds.attrs
    if "hb_n" in a:
        typer.echo(f"Herschel-Bulkley: sigma_d = {a['hb_sigma_d']:.4f} +- "
                   f"{a['hb_sigma_d_err']:.4f}, tau_HB = {a['hb_tau_hb']:.4g} +- "
                   f"{a['hb_tau_hb_err']:.2g}, n = {a['hb_n']:.3f} +- {a['hb_n_err']:.3f} "
                   f"(rates {a['hb_rate_min']:g} to {a['hb_rate_max']:g})")
    else:
        typer.echo(f"no Herschel-Bulkley fit: {a.get('hb_error')}")
    typer.echo(f"wrote {output} in {time.perf_counter() - t0:.1f} s")


@app.command()
def plot(file: Annotated[Path, typer.Argument(help="netCDF file written by epmflow.")],
         output: Annotated[Path | None, typer.Option(
             "--output", "-o", help="Image file, its format from its extension (png, pdf, "
                                    "svg, ...; default: FILE with .png); missing folders are "
                                    "created.", show_default=False)] = None,
         overwrite: ReplaceOpt = False) -> None:
    """Write the standard plot of an output file as an image (PNG by default)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backend_bases import FigureCanvasBase

    from .io import open_dataset
    from .plotting import plot_dataset

    if not file.exists():
        _fail(f"{file}: no such file")
    output = output or file.with_suffix(".png")
    formats = FigureCanvasBase.get_supported_filetypes()
    if output.suffix[1:].lower() not in formats:
        _fail(f"--output: {output.name}: unknown image format {output.suffix or '(none)'}; "
              f"supported: {', '.join(sorted(formats))}")
    if output.is_dir():
        _fail(f"--output: {output}: is a folder")
    if any(p.exists() and not p.is_dir() for p in output.parents):
        _fail(f"--output: {output}: a parent is a file, not a folder")
    _check_outputs(output, overwrite, [file])
    try:
        ds = open_dataset(file)
        ax = plot_dataset(ds)
    except (OSError, ValueError, KeyError) as err:
        _fail(f"{file}: {err}")
    output.parent.mkdir(parents=True, exist_ok=True)  # (as write_dataset does)
    ax.figure.savefig(output, dpi=120)
    typer.echo(f"wrote {output}")


RESPONSE_MAX = 4096


@app.command()
def response(geometry: Annotated[str, typer.Option(
                 help="periodic or channel (no-slip walls along x).")] = "periodic",
             lx: Annotated[int, typer.Option(help="Blocks along x (at most 4096).", min=2)
                           ] = 64,
             ly: Annotated[int, typer.Option(help="Blocks along y (channel width; at most "
                                                  "4096).", min=2)] = 64,
             row: Annotated[int | None, typer.Option(
                 help="Row of the event (default: the centre).", show_default=False)] = None,
             col: Annotated[int | None, typer.Option(
                 help="Column of the event (default: the centre).", show_default=False)
             ] = None,
             component: Annotated[str, typer.Option(help="xy (shear event) or xx.")] = "xy",
             refine: Annotated[int, typer.Option(help="Subblocks per block edge.", min=1,
                                                 max=8)] = 2,
             walls: Annotated[str, typer.Option(
                 help="Channel walls: boundary (lattice edges) or centre (wall rows).")
             ] = "boundary",
             wall_kernel: Annotated[str, typer.Option(
                 help="Channel wall terms: continuum (default) or lattice (the kernel "
                      "before issue 11; docs/walls.md).")] = "continuum",
             output: OutOpt = None, overwrite: ReplaceOpt = False) -> None:
    """Elastic response to a single plastic event: strain change and displacement maps."""
    from .analysis.response import single_event_response
    from .io import write_dataset
    from .propagators import GEOMETRIES
    from .propagators.channel import WALL_KERNELS, WALLS

    choices = {"geometry": (geometry, tuple(GEOMETRIES)),
               "component": (component, ("xy", "xx")),
               "walls": (walls, WALLS), "wall-kernel": (wall_kernel, WALL_KERNELS)}
    for name, (value, allowed) in choices.items():
        if value not in allowed:
            _fail(f"--{name}: must be one of {', '.join(allowed)} (got {value!r})")
    for name, value in (("lx", lx), ("ly", ly)):
        if value > RESPONSE_MAX:
            _fail(f"--{name}: at most {RESPONSE_MAX} blocks (got {value}): the response's maps "
                  "are dense, refine^2 points per block")
    for name, value, size in (("row", row, ly), ("col", col, lx)):
        if value is not None and not 0 <= value < size:
            _fail(f"--{name}: must be in 0..{size - 1} (got {value})")
    output = output or Path(f"response-{geometry}.nc")
    _check_outputs(output, overwrite)
    try:
        ds = single_event_response(geometry, lx, ly, row, col, component, refine, walls,
                                   wall_kernel)
    except ValueError as err:
        _fail(str(err))
    except MemoryError:
        _fail(f"--lx {lx} --ly {ly} --refine {refine}: not enough memory for this response; "
              "choose a smaller lattice")
    write_dataset(ds, output)
    a = ds.attrs
    j, i = a["row"], a["col"]
    own = float(ds[f"eps_{component}"].isel(y=j, x=i))
    typer.echo(f"unit {component} event at block (row {j}, col {i}) of a {lx} x {ly} "
               f"{geometry} lattice (refine {refine}): self-response eps_{component} = "
               f"{own:.6f}")
    typer.echo(f"wrote {output}")


ANALYSES = ("bulk", "fluidity", "babel")


@app.command()
def analyze(mode: Annotated[str, typer.Argument(
                help="bulk (the bulk flow curve's prediction of a channel, Fig. 9), fluidity "
                     "(fit of the cooperativity length xi0, Fig. 10) or babel (relative "
                     "deviations vs the Babel number, Fig. 11).")],
            channels: Annotated[list[Path], typer.Argument(
                help="Channel run files (netCDF); bulk takes one.")],
            flowcurve: Annotated[Path, typer.Option(
                help="Flow-curve file (epmflow flowcurve) giving the bulk rheology.")],
            output: OutOpt = None,
            form: Annotated[str, typer.Option(
                help="xi law: constant (xi = xi0) or power (xi0 (gamma_dot tau)^-1/4).")
            ] = "constant",
            xi0: Annotated[float | None, typer.Option(
                help="babel: the cooperativity length (default: fitted to the runs).",
                show_default=False)] = None,
            method: Annotated[str, typer.Option(
                help="Inverse flow curve: interpolate (the points) or hb (the fit).")
            ] = "interpolate", overwrite: ReplaceOpt = False) -> None:
    """Cooperativity analyses of channel runs against the bulk flow curve (paper section
    "Cooperativity in the bulk flow"); writes a Dataset and its figure (OUTPUT with .png)."""
    import matplotlib

    matplotlib.use("Agg")
    for name, value, allowed in (("mode", mode, ANALYSES), ("--form", form,
                                                            ("constant", "power")),
                                 ("--method", method, ("interpolate", "hb"))):
        if value not in allowed:
            _fail(f"{name}: must be one of {', '.join(allowed)} (got {value!r})")
    if xi0 is not None and not xi0 > 0:
        _fail(f"--xi0: must be > 0 (got {xi0})")
    if mode == "bulk" and len(channels) != 1:
        _fail(f"bulk: takes one channel file (got {len(channels)})")
    for path in [*channels, flowcurve]:
        if not path.exists():
            _fail(f"{path}: no such file")
    output = output or Path(f"analysis-{mode}.nc")
    _check_outputs({"output": output, "figure": output.with_suffix(".png")}, overwrite,
                   [*channels, flowcurve])
    from .analysis import cooperativity as coop
    from .io import open_dataset, write_dataset
    from .plotting import cooperativity as cplot

    try:
        runs = [open_dataset(p) for p in channels]
        fc = open_dataset(flowcurve)
        if any(r.attrs.get("geometry") != "channel" for r in runs):
            _fail("analyze: the run files must be channel runs (protocol channel or couette)")
        if fc.attrs.get("kind") != "flowcurve":
            _fail(f"{flowcurve}: not a flow-curve file (kind {fc.attrs.get('kind')!r})")
        if mode == "bulk":
            ds = coop.bulk_prediction(runs[0], fc, method=method)
            ax = cplot.plot_bulk_prediction(runs[0], ds)
        elif mode == "fluidity":
            fit, ds = coop.fit_channel_xi0(runs, fc, form=form, method=method)
            ax = cplot.plot_fluidity_fits(runs, [fit])
            typer.echo(f"xi0 = {fit.xi0:.4g} +- {fit.xi0_err:.2g} a ({fit.form}), rms "
                       f"residual {fit.rms_residual:.3g}, {fit.n_points} points")
        else:
            if xi0 is None:
                xi0 = coop.fit_channel_xi0(runs, fc, form=form, method=method)[0].xi0
            ds = coop.collect_babel(runs, fc, xi0, form=form, method=method)
            ax = cplot.plot_babel(ds)
            typer.echo(f"{ds.sizes['point']} points, Spearman rho = "
                       f"{ds.attrs['spearman_rho']:.3f} (xi0 = {xi0:.4g})")
    except (ValueError, KeyError, OSError) as err:
        _fail(f"analyze {mode}: {err}")
    from .config import Config
    from .io import standard_attrs

    ds.attrs.setdefault("kind", f"analysis_{mode}")
    ds.attrs.update({k: v for k, v in standard_attrs(Config.model_validate({}),
                                                     f"analysis {mode}").items()
                     if k.startswith("version_")})
    ds.attrs["sources"] = ", ".join(str(p) for p in channels)
    ds.attrs["flowcurve_source"] = str(flowcurve)
    write_dataset(ds, output)
    png = output.with_suffix(".png")
    ax.figure.savefig(png, dpi=110)
    typer.echo(f"wrote {output} and {png}")


FITS = ("scales", "full")


@app.command()
def calibrate(data: Annotated[Path, typer.Argument(
                  help="CSV of a measured flow curve: shear rate (1/s), stress (Pa), "
                       "optionally a sample column.")],
              output: OutOpt = None,
              sample: Annotated[str | None, typer.Option(
                  help="Sample id (needed when the file holds several).",
                  show_default=False)] = None,
              rate_min: Annotated[float | None, typer.Option(
                  "--rate-min", help="Lowest measured rate fitted (1/s).",
                  show_default=False)] = None,
              rate_max: Annotated[float | None, typer.Option(
                  "--rate-max", help="Highest measured rate fitted (1/s).",
                  show_default=False)] = None,
              fit: Annotated[str, typer.Option(
                  help="scales: stress and time scales onto a model flow curve; full: "
                       "also sigma_uy, x_loc, x_res.")] = "scales",
              flowcurve: Annotated[Path | None, typer.Option(
                  help="scales: the model's flow curve (epmflow flowcurve; default: the "
                       "paper's parameters on a 16 x 16 lattice, simulated here).",
                  show_default=False)] = None,
              rate_column: Annotated[str, typer.Option(
                  help="Shear-rate column: a name or a 0-based position.")
              ] = "shear_rate_1/s",
              stress_column: Annotated[str, typer.Option(
                  help="Stress column: a name or a position.")] = "stress_Pa",
              sample_column: Annotated[str, typer.Option(
                  help="Sample column: a name or a position (ignored if absent).")
              ] = "sample_id",
              lattice: Annotated[int, typer.Option(
                  help="full: side of the design's lattices.", min=8, max=256)] = 16,
              points: Annotated[int, typer.Option(
                  help="full: design points per round.", min=12, max=400)] = 24,
              rounds: Annotated[int, typer.Option(
                  help="full: design rounds.", min=1, max=6)] = 3,
              runs: Annotated[Path | None, typer.Option(
                  help="full: keep the design's runs in this folder (a second call reuses "
                       "them).", show_default=False)] = None,
              workers: Annotated[int, typer.Option(
                  help="Dask worker processes for the design (1: here).", min=1)] = 1,
              progress: ProgressOpt = None, overwrite: ReplaceOpt = False) -> None:
    """Fit the model to a measured flow curve: stress and time scales (--fit scales) or also
    sigma_uy, x_loc, x_res (--fit full); writes a Dataset and its figure (OUTPUT .png)."""
    import matplotlib

    matplotlib.use("Agg")
    if fit not in FITS:
        _fail(f"--fit: must be one of {', '.join(FITS)} (got {fit!r})")
    for name, value in (("--rate-min", rate_min), ("--rate-max", rate_max)):
        if value is not None and not 0 < value < float("inf"):
            _fail(f"{name}: must be a positive finite number (got {value})")
    if rate_min is not None and rate_max is not None and rate_min >= rate_max:
        _fail(f"--rate-min: must be below --rate-max (got {rate_min} >= {rate_max})")
    if fit == "full" and flowcurve is not None:
        _fail("--flowcurve: only with --fit scales (--fit full simulates its own curves)")
    for path in [data] + ([flowcurve] if flowcurve is not None else []):
        if not path.exists():
            _fail(f"{path}: no such file")
    from .analysis import calibration as cal
    from .io import open_dataset, write_dataset

    output = output or Path(f"{data.stem}{'-' + sample if sample else ''}-calibration.nc")
    _check_outputs({"output": output, "figure": output.with_suffix(".png")}, overwrite,
                   [data, flowcurve])
    try:
        curves = cal.load_flow_curve_csv(data, sample, rate_column, stress_column,
                                         sample_column)
        if len(curves) > 1:
            _fail(f"--sample: {data} holds {len(curves)} samples; choose one of "
                  f"{', '.join(curves)}")
        measured = next(iter(curves.values()))
        cal.check_determinable(measured.window(rate_min, rate_max),
                               2 + (len(cal.NAMES) if fit == "full" else 0))
        if flowcurve is not None:
            fc = open_dataset(flowcurve)
            if fc.attrs.get("kind") != "flowcurve":
                _fail(f"{flowcurve}: not a flow-curve file (kind {fc.attrs.get('kind')!r})")
    except ValueError as err:
        _fail(str(err))
    from .config import default_config

    t0 = time.perf_counter()
    config = default_config().replace(lattice={"lx": lattice, "ly": lattice})
    show = config.run.progress if progress is None else progress  # (the help's default)
    try:
        if fit == "full":
            client_cm = _client(workers)
            with client_cm as client:
                result = cal.calibrate(measured, config, rate_min, rate_max, lattice, points,
                                       rounds, client=client, folder=runs, progress=show)
            scales, model_rates, model_stress = (result.scales, result.rates,
                                                 result.fitted_curve)
            config = config.replace(material=result.values)
        else:
            result = None
            if flowcurve is None:
                from .analysis.flowcurve import run_flow_curve

                fc = run_flow_curve(config, cal.CAL_RATES, 1, progress=show)
            else:
                config = _dataset_config_or_default(fc)
            scales = cal.fit_scales(fc, measured, rate_min, rate_max)
            model_rates, model_stress = fc.shear_rate.values, fc.stress.values
    except ValueError as err:
        _fail(f"calibrate: {err}")
    ds = cal.calibration_dataset(measured, scales, model_rates, model_stress, result, config)
    ds.attrs["data_file"] = str(data)
    write_dataset(ds, output)
    from .plotting.calibration import plot_calibration

    axes = plot_calibration(ds)
    png = output.with_suffix(".png")
    axes[0].figure.savefig(png, dpi=110)
    a = ds.attrs
    typer.echo(f"sample {a['sample'] or '-'}: {a['n_points']} points, {a['rate_min']:.3g} to "
               f"{a['rate_max']:.3g} 1/s, data scatter {a['data_scatter']:.3f}")
    typer.echo(f"stress_scale = {a['stress_scale']:.4g} +- {a['stress_scale_err']:.2g} Pa per "
               f"sigma_y, time_scale = {a['time_scale']:.4g} +- {a['time_scale_err']:.2g} s "
               f"per tau, rms relative residual {a['rms_relative_residual']:.3f}")
    if result is not None:
        typer.echo(", ".join(f"{k} = {a[k]:.4g} +- {a[k + '_err']:.2g}" for k in cal.NAMES)
                   + f" ({a['calibration_design_points']} design points, chi2/dof "
                     f"{a['chi2_reduced']:.2f})")
        if result.at_bound:
            typer.echo(f"warning: {', '.join(result.at_bound)} at an edge of the design box "
                       "(a bound, not an optimum: more --rounds move it)", err=True)
    typer.echo(f"wrote {output} and {png} in {time.perf_counter() - t0:.1f} s")


def _dataset_config_or_default(ds):
    from .config import default_config
    from .io import dataset_config

    try:
        return dataset_config(ds.attrs)
    except (KeyError, ValueError):
        return default_config()


def _connect(scheduler: str):
    """A client of the Dask scheduler at ``scheduler``, connected before any compute: one
    line and exit 2 for a malformed address or one that does not answer in 20 s."""
    import copy

    import dask
    from dask.distributed import Client

    from .io import first_line

    saved = copy.deepcopy(dask.config.config)
    try:
        return Client(scheduler, timeout="20s")
    except Exception as err:  # noqa: BLE001 - ValueError, OSError, TimeoutError, ...
        # (a client that failed to start has already made itself dask's scheduler: undone,
        # or every later compute of this process asks for a client that is not there)
        dask.config.config.clear()
        dask.config.config.update(saved)
        _fail(f"--scheduler {scheduler}: cannot connect ({type(err).__name__}: "
              f"{first_line(err)})")


def _client(workers: int):
    import contextlib

    if workers > 1:
        from .sweep import local_client

        return local_client(workers)
    return contextlib.nullcontext(None)


sweep_app = typer.Typer(no_args_is_help=True, help="Parameter sweeps that resume: run, "
                                                    "status, collect (docs/sweeps.md).",
                        rich_markup_mode=None)
app.add_typer(sweep_app, name="sweep")
SweepArg = Annotated[Path, typer.Argument(help="Sweep TOML file: [base], [axes], [sweep].")]


def _load_sweep(path: Path):
    from .config import ConfigError
    from .sweep import load_sweep

    try:
        return load_sweep(path)
    except ConfigError as err:
        _fail(str(err))


@sweep_app.command("run")
def sweep_run(spec: SweepArg,
              workers: Annotated[int | None, typer.Option(
                  help="Local Dask worker processes (default: one per core this process may "
                       "use, as a batch allocation or container limits it; 1: run here, "
                       "one after the other).", min=1, show_default=False)] = None,
              scheduler: Annotated[str | None, typer.Option(
                  help="Address of a running Dask scheduler, e.g. tcp://host:8786.",
                  show_default=False)] = None,
              overwrite: Annotated[bool, typer.Option(
                  help="Redo runs whose file exists.")] = False,
              ensemble: Annotated[bool, typer.Option(
                  help="With --workers 1: runs that start afresh and differ only by seed or "
                       "material scalars go together, as one ensemble (one batched FFT and "
                       "one compiled pass per step; each run bit for bit its single run, "
                       "with its own file and checkpoint).")] = True,
              progress: ProgressOnOpt = True) -> None:
    """Run every unfinished run of a sweep (finished ones are kept, interrupted ones resume).

    Exit status: 0 all runs done; 1 some failed (see the .error.txt files in the sweep's
    folder); 2 bad input; 130 / 143 / 138 stopped by SIGINT / SIGTERM / SIGUSR1 (run it again
    to continue)."""
    from .config import ConfigError
    from .sweep import SweepInterrupted, run_sweep

    sweep = _load_sweep(spec)
    if workers is not None and scheduler is not None:
        _fail("--workers and --scheduler: choose one")
    client_cm = _connect(scheduler) if scheduler is not None else _client(1)
    typer.echo(f"sweep {spec}: {sweep.describe()}; folder {sweep.folder}")
    t0 = time.perf_counter()
    try:
        with client_cm as client:
            res = run_sweep(sweep, client=client, workers=workers, progress=progress,
                            overwrite=overwrite, ensemble=ensemble)
    except ConfigError as err:
        _fail(str(err))
    except SweepInterrupted as err:
        typer.echo(str(err), err=True)
        raise typer.Exit(128 + int(err.signum)) from None
    typer.echo(f"{len(res.done)} run(s) done ({len(res.resumed)} resumed from a checkpoint), "
               f"{len(res.skipped)} already finished, {len(res.failed)} failed, in "
               f"{time.perf_counter() - t0:.1f} s")
    if res.failed:
        for name, err in res.failed.items():
            typer.echo(f"failed: {name}: {err}", err=True)
        raise typer.Exit(1)


@sweep_app.command("status")
def sweep_status_cmd(spec: SweepArg) -> None:
    """Counts of done, running, failed and pending runs (and the failures' errors)."""
    from .sweep import sweep_status

    sweep = _load_sweep(spec)
    st = sweep_status(sweep)
    c = st["counts"]
    typer.echo(f"{sweep.folder}: {len(sweep.runs)} runs: {c['done']} done, {c['running']} "
               f"running, {c['failed']} failed, {c['pending']} pending "
               f"({st['resumable']} with a checkpoint)"
               + (f", {c['damaged']} damaged" if c["damaged"] else ""))
    for name, state in st["runs"].items():
        if state == "failed":
            typer.echo(f"failed: {name}: {st['errors'].get(name)}")
        elif state == "damaged":
            typer.echo(f"damaged: {name}: {st['damage'][name]} (`epmflow sweep run` sets it "
                       "aside and runs it again)")


@sweep_app.command("collect")
def sweep_collect(spec: SweepArg, output: OutOpt = None,
                  mean: Annotated[bool, typer.Option(
                      "--mean", help="Also write the mean and standard error over seeds "
                                     "(OUTPUT with -mean.nc).")] = False,
                  overwrite: ReplaceOpt = False) -> None:
    """All finished runs as one netCDF file with the sweep's axes and seed as dimensions."""
    from .io import write_dataset
    from .sweep import collect_sweep, seed_mean

    sweep = _load_sweep(spec)
    output = output or Path(f"{spec.stem}-all.nc")
    outputs = {"output": output}
    if mean:
        outputs["mean"] = output.with_name(output.stem + "-mean.nc")
    inputs = [spec, *getattr(sweep, "inputs", ())]
    if sweep.folder is not None:
        inputs += [p for r in sweep.runs for p in (r.output, r.checkpoint) if p is not None]
    _check_outputs(outputs, overwrite, inputs)
    if sweep.folder is not None:
        _check_outputs(outputs, True, [sweep.folder / "sweep.toml",
                                       sweep.folder / "status.json"])
    try:
        ds = collect_sweep(sweep)
    except ValueError as err:
        _fail(str(err))
    write_dataset(ds, output)
    typer.echo(f"wrote {output}: {ds.attrs['runs_collected']} of {ds.attrs['runs_total']} "
               f"runs; missing: {ds.attrs['missing_runs']}")
    if mean:
        path = output.with_name(output.stem + "-mean.nc")
        write_dataset(seed_mean(ds), path)
        typer.echo(f"wrote {path}")


@app.command()
def paper(smoke: Annotated[bool, typer.Option(
              "--smoke", help="Every figure from tiny runs (seconds; the test suite).")] = False,
          quick: Annotated[bool, typer.Option(
              "--quick", help="Small lattices, short runs (the default; minutes on 2 cores).")
          ] = False,
          full: Annotated[bool, typer.Option(
              "--full", help="The sizes and lengths of the documented results (a cluster).")
          ] = False,
          output: Annotated[Path, typer.Option(
              "--output", "-o", help="Folder of the report, figures, data and runs.")
          ] = Path("paper"),
          workers: Annotated[int, typer.Option(
              help="Local Dask worker processes (1: run here, one after the other).", min=1)
          ] = 1,
          scheduler: Annotated[str | None, typer.Option(
              help="Address of a running Dask scheduler, e.g. tcp://host:8786.",
              show_default=False)] = None,
          progress: ProgressOnOpt = True) -> None:
    """Reproduce the paper: run (or reuse) every figure's runs, write figures/figNN.png and
    .pdf, data/, report.html and report.md (docs/paper.md). A killed call resumes.

    Exit status: 0 done; 1 some figure failed (its page says why); 2 bad input;
    130 / 143 stopped by a signal (run it again to continue)."""
    import shlex

    from .paper import build_paper
    from .sweep import SweepInterrupted

    chosen = [name for name, on in (("smoke", smoke), ("quick", quick), ("full", full)) if on]
    if len(chosen) > 1:
        _fail(f"choose one of --smoke, --quick, --full (got {', '.join(chosen)})")
    if workers > 1 and scheduler is not None:
        _fail("--workers and --scheduler: choose one")
    size = chosen[0] if chosen else "quick"
    if str(output).strip() == "":
        _fail("--output '': an empty path; give a folder")
    if output.exists() and not output.is_dir():
        _fail(f"--output {output}: is a file; paper writes a folder (report, figures, data, "
              "runs): choose a folder")
    if any(p.exists() and not p.is_dir() for p in output.parents):
        _fail(f"--output {output}: a parent is a file, not a folder")
    if scheduler is not None:
        client_cm = _connect(scheduler)
    else:
        client_cm = _client(workers)
    command = "epmflow paper " + shlex.join(sys.argv[2:]) if sys.argv[1:2] == ["paper"] \
        else f"epmflow paper --{size} -o {output}"
    t0 = time.perf_counter()
    try:
        with client_cm as client:
            res = build_paper(output, size, client=client, progress=progress, command=command)
    except SweepInterrupted as err:
        done = str(err).split(";")[0]
        typer.echo(f"{done}; run the same command again to continue", err=True)
        raise typer.Exit(128 + int(err.signum)) from None
    n = sum(len(v) for v in res.verdicts.values())
    from .paper.figures import VERDICTS

    counts = {k: sum(x.verdict == k for v in res.verdicts.values() for x in v)
              for k in VERDICTS}
    typer.echo(f"{len(res.figures)} figures, {n} verdicts ("
               + ", ".join(f"{c} {k}" for k, c in counts.items())
               + f"); {res.runs_new} run files made, {res.runs_reused} reused; "
                 f"{time.perf_counter() - t0:.0f} s")
    typer.echo(f"wrote {res.html} and {res.markdown}")
    for key, err in res.failed.items():
        typer.echo(f"failed: {key}: {err}", err=True)
    if res.failed:
        raise typer.Exit(1)


@app.command()
def animate(file: Annotated[Path, typer.Argument(help="A run written with snapshots "
                                                      "(run.snapshots = true).")],
            output: Annotated[Path | None, typer.Option(
                "--output", "-o", help="Movie file: .gif or .mp4 (needs ffmpeg; default: "
                                       "FILE with .gif).", show_default=False)] = None,
            fps: Annotated[int, typer.Option(help="Frames per second.", min=1)] = 10,
            every: Annotated[int, typer.Option(help="Use every n-th snapshot.", min=1)] = 1,
            max_frames: Annotated[int | None, typer.Option(
                help="At most this many frames, evenly spaced.", min=1,
                show_default=False)] = None,
            progress: ProgressOnOpt = True, overwrite: ReplaceOpt = False) -> None:
    """Movie of a run's snapshots: block stresses, plastic blocks and, for a channel, the
    velocity profile beside the fields."""
    from .io import first_line, open_dataset
    from .plotting.movie import MovieError, animate_run, movie_frames

    output = output or file.with_suffix(".gif")
    _check_outputs(output, overwrite, [file])
    try:
        ds = open_dataset(file)
    except (OSError, ValueError) as err:
        _fail(f"{file}: cannot read it as a netCDF file ({first_line(err)})")
    try:
        n = len(movie_frames(ds, max_frames, every))
        animate_run(ds, output, fps=fps, max_frames=max_frames, every=every,
                    progress=bool(progress))
    except MovieError as err:
        _fail(str(err))
    typer.echo(f"wrote {output} ({n} frames)")


@app.command("config")
def show_config(config: ConfigArg = None, set_: SetOpt = None,
                protocol: Annotated[str | None, typer.Option(
                    help="Write a configuration of this protocol (loading.protocol), with "
                         "only the tables and [loading] fields it reads (a value of "
                         "loading.protocol; without CONFIG a wall-bounded one starts from "
                         "the embedded channel job).", show_default=False)] = None,
                bare: Annotated[bool, typer.Option(
                    "--bare", help="Without the comments.")] = False) -> None:
    """Print the configuration (default, or CONFIG with overrides) as TOML, every field with
    its description, units, allowed values and default as comments (it reads back as is)."""
    from .config import ConfigError, commented_toml, default_config, load_config
    from .protocols import PROTOCOLS

    if protocol is not None and protocol not in PROTOCOLS:
        _fail(f"--protocol: must be one of {', '.join(PROTOCOLS)} (got {protocol!r})")
    overrides = list(set_ or [])
    base = None
    if protocol is not None:
        overrides.insert(0, f"loading.protocol={protocol!r}".replace("'", '"'))
        if config is None and PROTOCOLS[protocol].geometry == "channel":
            base = default_config("channel")
        drives = ("couette_cell.drive", "loading.wall_stress", "loading.wall_velocity")
        if (protocol == "couette_cell" and config is None
                and not any(o.strip().startswith(drives) for o in overrides)):
            overrides.append("couette_cell.drive=wall_stress")  # (a template: torque control)
    try:
        cfg = load_config(config, overrides, base=base)
    except ConfigError as err:
        _fail(str(err))
    typer.echo(cfg.to_toml() if bare else commented_toml(cfg, protocol), nl=False)


def main() -> None:  # pragma: no cover - entry point (tests: tests/test_bad_input.py)
    """The ``epmflow`` command. Ctrl-C outside a run's steps (start-up: imports, compiled
    kernels, FFT plans; or while a result is written) prints one line and exits with 130."""
    try:
        app()
    except KeyboardInterrupt:  # (outside the typer app)
        _interrupted()
    except ImportError as exc:
        # Ctrl-C while a compiled extension (numba's) initialises: it fails to import
        if isinstance(exc.__context__, KeyboardInterrupt):
            _interrupted()
        raise
    except SystemExit as exc:
        # typer turns a KeyboardInterrupt inside a command into a silent exit 130
        if isinstance(getattr(exc.__context__, "__cause__", None), KeyboardInterrupt):
            _interrupted()
        raise


def _interrupted() -> None:
    sys.stderr.write("interrupted (SIGINT) before the run started or while its output was "
                     "written: no output written\n")
    sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
