"""The Python entry points: run one simulation, resume one, get an xarray Dataset.

>>> import epmflow
>>> cfg = epmflow.default_config().replace(lattice={"lx": 32, "ly": 32}, run={"t_end": 50})
>>> ds = epmflow.simulate(cfg, progress=False)
>>> float(ds.mean_stress_xy[-1]) > 0
True
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import xarray as xr

from .checkpoints import load_checkpoint
from .config import Config, default_config
from .io import (
    OutputLock,
    check_free_space,
    check_output_paths,
    check_replace,
    standard_attrs,
    write_dataset,
)
from .simulation import RunOutcome, Simulation, run
from .trackers import Checkpointer, DivergenceGuard, ProgressBar, Recorder, recorder_state

__all__ = ["simulate", "resume", "build_trackers", "run_dataset", "DivergenceError",
           "EmptyRunError"]


def build_trackers(sim: Simulation, progress: bool | None = None) -> list:
    """The recorders a protocol needs, then the progress bar (protocol-specific ones first)."""
    cfg = sim.config.run
    recorders = [Recorder(sim.protocol.sample_interval(), snapshots=cfg.snapshots)]
    recorders.extend(sim.protocol.recorders(sim))
    show = cfg.progress if progress is None else progress
    return recorders + [ProgressBar(enabled=show, desc=sim.protocol.name)]


def run_dataset(sim: Simulation, recorders: list, outcome: RunOutcome | None = None,
                ) -> xr.Dataset:
    """Merge what the recorders hold into the run's Dataset, with the standard attrs."""
    parts = [r.to_dataset(sim) for r in recorders if hasattr(r, "to_dataset")]
    ds = xr.merge(parts, combine_attrs="drop_conflicts") if parts else xr.Dataset()
    extra: dict[str, Any] = {
        "protocol": sim.protocol.name,
        "protocol_description": sim.protocol.describe(),
        "geometry": sim.protocol.geometry,
        "propagator_refine": sim.config.lattice.refine,
        "dt": sim.dt,
        "steps_total": int(sim.state.step),
        "time_final": float(sim.time),
        "strain_final": float(sim.state.strain),
        "backend": sim.config.run.backend,
        "fft_backend": sim.propagator.fft_backend,
        "fft_threads": sim.propagator.fft_threads,  # (run.fft_threads, or the automatic choice)
        "stepping_paths": ", ".join(f"{k} {v}" for k, v in sim.path_steps.items()),
        "steppers": ", ".join(s.name for s in sim.steppers),
        "step_hooks": ", ".join(h.name for h in sim.hooks) or "none",
        "convection": int(sim.protocol.convection),
        "state_update_order": "rates and plastic source at step start; Euler stress update; "
                              "switches by exponential clocks (P = 1 - exp(-rate dt) per step)",
    }
    extra.update(sim.protocol.attrs())
    for hook in sim.hooks:
        extra.update(hook.attrs())
    if outcome is not None:
        if outcome.signal is not None:
            import signal

            extra["stop_signal"] = signal.Signals(outcome.signal).name
        extra.update(stop_reason=outcome.stop_reason, wall_seconds=outcome.wall_seconds,
                     steps_this_call=outcome.steps)
    ds.attrs.update(standard_attrs(sim.config, "run", **extra))
    if outcome is not None:  # derived results of the whole run (oscillatory moduli)
        ds = sim.protocol.postprocess(ds)
    return ds


class EmptyRunError(ValueError):
    """A run that would take no step or keep no sample; the message is one line."""


def check_run_length(sim: Simulation, t_end: float) -> None:
    """Refuse, before any compute, a run that would take no step (``t_end`` below one time
    step), keep no sample (``t_end`` below one sample interval) or go back in time
    (``resume --t-end`` before the checkpoint; a checkpoint already at ``t_end`` is allowed:
    resuming it writes the finished run's output)."""
    t_end = float(t_end)
    if sim.state.step:
        if t_end < sim.time - 0.5 * sim.dt:
            raise EmptyRunError(f"run.t_end = {t_end:g}: before the checkpoint's time "
                                f"{sim.time:g}; nothing to run")
        return
    if t_end < sim.dt * (1 - 1e-9):
        raise EmptyRunError(f"run.t_end = {t_end:g}: nothing to run (below dt = {sim.dt:g})")
    interval = sim.protocol.sample_interval()
    if t_end < interval * (1 - 1e-9):
        raise EmptyRunError(f"run.t_end = {t_end:g}: no sample would be recorded (the sample "
                            f"interval is {interval:g}; lower run.record_interval or raise "
                            "run.t_end)")


class DivergenceError(RuntimeError):
    """A run stopped by the divergence guard (:class:`~epmflow.trackers.DivergenceGuard`);
    the message is one line (step, likely cause, fix, where the last good state is).
    ``dataset``: what the run recorded (its output, written if one was asked for)."""

    def __init__(self, message: str, dataset: xr.Dataset | None = None):
        super().__init__(message)
        self.dataset = dataset


def expected_sizes(sim: Simulation, t_end: float) -> tuple[int, int]:
    """Rough bytes of a run's output and of its checkpoint with its data segments (for the
    free-space check before the first step): samples x (series + snapshots + profiles),
    the state and the steppers' arrays."""
    n = sim.state.plastic.size
    ly = sim.state.plastic.shape[0]
    interval = sim.protocol.sample_interval()
    samples = int(t_end / interval) + 1
    per_sample = 8 * 8 + 8 * ly + (17 * n if sim.config.run.snapshots else 0)
    output = samples * per_sample + 200 * n + 100_000
    return output, output + 120 * n + 100_000


def _execute(sim: Simulation, trackers: list, output, checkpoint, t_end=None,
             checkpoint_at_end: bool = True, journal=None, overwrite: bool = True,
             resuming: bool = False) -> xr.Dataset:
    t_end = sim.config.run.t_end if t_end is None else t_end
    check_output_paths(output, checkpoint)  # before the first step
    if not overwrite:
        check_replace(output, checkpoint, sim.config, t_end, resuming)
    check_run_length(sim, t_end)
    out_bytes, ck_bytes = expected_sizes(sim, t_end)
    check_free_space({output: 2 * out_bytes, checkpoint: ck_bytes})
    with OutputLock({"output": output, "checkpoint": checkpoint}):  # (a second run: refused)
        return _run_to_files(sim, trackers, output, checkpoint, t_end, checkpoint_at_end,
                             journal)


def _run_to_files(sim: Simulation, trackers: list, output, checkpoint, t_end,
                  checkpoint_at_end: bool, journal) -> xr.Dataset:
    recs = [t for t in trackers if hasattr(t, "to_dataset")]
    ckp = None
    if checkpoint is not None:
        rc = sim.config.run
        ckp = Checkpointer(checkpoint, recs, rc.checkpoint_interval, rc.checkpoint_min_seconds,
                           checkpoint_at_end, rc.checkpoint_wall_interval, journal)
        trackers = trackers + [ckp]
    # the guard keeps a copy of the last good state 10 times per checkpoint interval (30 s
    # by default: a copy of the state costs nothing at that rate, even at 4096 x 4096)
    keep = max(1.0, 0.1 * sim.config.run.checkpoint_wall_interval)
    guard = DivergenceGuard(sim.protocol.sample_interval(), ckp, keep_seconds=keep)
    if ckp is not None:
        ckp.guard = guard
    trackers = trackers + [guard]
    outcome = run(sim, trackers, t_end=t_end)
    sim.sync_host()
    ds = run_dataset(sim, recs, outcome)
    if ckp is not None and ckp.failures:
        ds.attrs["checkpoint_failures"] = len(ckp.failures)
    if output is not None:
        write_dataset(ds, output)
    if outcome.stop_reason == "diverged":
        raise DivergenceError(sim.diverged, ds)
    return ds


def _as_config(config) -> Config:
    """``config``, or a configuration from a dict of tables (validated: :class:`ConfigError`
    naming the field), or the default for None."""
    from .config import ConfigError, format_validation_error

    if config is None:
        return default_config()
    if isinstance(config, dict):
        from pydantic import ValidationError

        try:
            return Config.model_validate(config)
        except ValidationError as err:
            raise ConfigError(format_validation_error(err)) from None
    if not isinstance(config, Config):
        raise ConfigError(f"config: must be an epmflow Config or a dict of tables (got "
                          f"{type(config).__name__})")
    return config


def _build(config: Config, **kw) -> Simulation:
    """The simulation of ``config``; what its inputs cannot give (a ``material.sites`` or
    ``startup.initial_state`` file of the wrong kind or size) is a :class:`ConfigError`,
    before any step."""
    from .config import ConfigError
    from .io import first_line

    try:
        return Simulation(config, **kw)
    except ConfigError:
        raise
    except (ValueError, KeyError, OSError) as err:
        raise ConfigError(first_line(err)) from None


def simulate(config: Config | None = None, output: str | Path | None = None,
             checkpoint: str | Path | None = None, progress: bool | None = None,
             checkpoint_at_end: bool = True, overwrite: bool = True) -> xr.Dataset:
    """Run one simulation and return its Dataset.

    Parameters
    ----------
    config
        Validated configuration (default: :func:`~epmflow.config.default_config`).
    output
        Optional netCDF path, written atomically at the end (also after Ctrl-C).
    checkpoint
        Optional checkpoint path (and its data folder, :mod:`epmflow.checkpoints`): written
        every ``run.checkpoint_interval`` of simulated time, every
        ``run.checkpoint_wall_interval`` wall seconds (default 300), when the run is stopped
        (Ctrl-C, SIGTERM, SIGUSR1, ``run.wall_time``) and at the end; ``resume`` continues
        from it.
    progress
        Show a progress bar (default: ``run.progress``).
    checkpoint_at_end
        ``False``: no checkpoint when the run reaches its end (only periodic ones and one
        when it is stopped before).
    overwrite
        ``False``: refuse (:class:`~epmflow.io.OutputPathError`, before any compute) to
        replace an existing output or checkpoint (the command line's default).

    Raises
    ------
    DivergenceError
        The stress became NaN or runaway (after writing the output and, with a checkpoint,
        the last good state).
    """
    config = _as_config(config)
    sim = _build(config)
    trackers = build_trackers(sim, progress)
    return _execute(sim, trackers, output, checkpoint, checkpoint_at_end=checkpoint_at_end,
                    overwrite=overwrite)


def resume(checkpoint: str | Path, output: str | Path | None = None,
           t_end: float | None = None, progress: bool | None = None,
           new_checkpoint: str | Path | None = None,
           checkpoint_at_end: bool = True, overwrite: bool = True) -> xr.Dataset:
    """Continue a run from its checkpoint (to ``t_end``, default the configured one).

    The returned Dataset holds the whole run: what was recorded before the checkpoint and
    after. The checkpoint is updated in place unless ``new_checkpoint`` is given. A
    checkpoint that cannot be resumed raises :class:`~epmflow.checkpoints.CheckpointError`
    (one line). ``overwrite=False``: refuse to replace an output unless it is this run's,
    no longer than this resume goes.
    """
    ck = load_checkpoint(checkpoint)
    config = ck.config
    if t_end is not None:
        config = config.replace(run={"t_end": float(t_end)})
    sim = _build(config, snapshot=ck.snapshot)
    trackers = build_trackers(sim, progress)
    recs = [t for t in trackers if hasattr(t, "to_dataset")]
    names = [r.name for r in recs]
    if len(set(names)) != len(names):  # pragma: no cover - a guard for new recorders
        raise RuntimeError(f"recorders must have distinct names: {names}")
    for i, r in enumerate(recs):  # (recorders without state may be newer than the file)
        r.set_state(recorder_state(ck.tracker_state, r, i), ck.recorder_data(i))
    target = Path(new_checkpoint or checkpoint)
    same = target.resolve() == Path(checkpoint).resolve()
    return _execute(sim, trackers, output, target, t_end, checkpoint_at_end,
                    ck.journal if same else None, overwrite, resuming=True)
