"""Many runs of one lattice in one process: an ensemble's run loop and its entry point.

:func:`simulate_ensemble` runs configurations that differ only by ``run.seed`` or by the
material's scalars (``mu``, ``tau``, ``sigma_y``, ``sigma_uy``, ``x_loc``, ``x_res``) as one
:class:`~epmflow.steppers.ensemble.Ensemble` (one batched FFT and one compiled pass per
step for all of them; on several cores, one per thread:
:class:`~epmflow.steppers.ensemble.EnsembleLanes`) and returns each run's Dataset, as
:func:`epmflow.simulate` would (recorders, divergence guard and attributes per run;
``stepping_paths`` says ``ensemble``, ``wall_seconds`` is the run's share of the
ensemble's time). :func:`ensemble_refusal` says
why configurations cannot be one (``None``: they can); the callers (the flow curve, sweeps
run here) then run them one by one. Used by ``epmflow flowcurve`` unless ``--no-ensemble``.
"""

from __future__ import annotations

import contextlib
import math
import time as _time
from collections.abc import Sequence
from pathlib import Path

import xarray as xr

from .api import (
    DivergenceError,
    _as_config,
    _build,
    build_trackers,
    check_run_length,
    run_dataset,
)
from .config import Config
from .io import OutputLock, check_output_paths
from .protocols import build_protocol
from .simulation import RunOutcome, _SigintFlag, call_due, next_chunk, stop_reason
from .steppers.ensemble import EnsembleLanes, EnsembleStepper
from .trackers import Checkpointer, DivergenceGuard

__all__ = ["simulate_ensemble", "run_ensemble", "ensemble_refusal", "ensemble_key",
           "MATERIAL_SCALARS"]

MATERIAL_SCALARS = ("mu", "tau", "sigma_y", "sigma_uy", "x_loc", "x_res")
"""The material fields in which the replicas of an ensemble may differ (besides the seed)."""


def ensemble_key(config: Config) -> str:
    """What the replicas of one ensemble share: the configuration without ``run.seed``,
    ``run.progress`` and the material scalars (runs with equal keys may be one ensemble)."""
    data = config.model_dump(mode="json")
    data["run"].pop("seed", None)
    data["run"].pop("progress", None)
    for name in MATERIAL_SCALARS:
        data["material"].pop(name, None)
    return repr(sorted((k, repr(v)) for k, v in data.items()))


def ensemble_refusal(configs: Sequence[Config]) -> str | None:
    """Why ``configs`` cannot run as one ensemble (one line), or ``None``: two or more
    configurations with one :func:`ensemble_key`, which the ensemble stepper supports (CPU
    backend, periodic geometry, a protocol without step hooks, a uniform material)."""
    configs = list(configs)
    if len(configs) < 2:
        return "an ensemble needs two or more runs"
    key = ensemble_key(configs[0])
    for i, cfg in enumerate(configs):
        if ensemble_key(cfg) != key:
            return f"run {i} differs from run 0 by more than its seed and material scalars"
        protocol = build_protocol(cfg)
        if not EnsembleStepper.supports(protocol, cfg) or not protocol.drive(0).constant:
            return ("the ensemble takes the CPU backend, the periodic geometry, protocols "
                    "with a constant drive and without step hooks (no convection) and a "
                    "uniform material")
    return None


def simulate_ensemble(configs: Sequence[Config], progress: bool = False,
                      checkpoints: Sequence[str | Path | None] | None = None,
                      checkpoint_at_end: bool = True,
                      threads: int | None = None) -> list[xr.Dataset]:
    """Run ``configs`` as one ensemble (see the module docstring) and return their Datasets.

    Parameters
    ----------
    configs
        Two or more configurations that :func:`ensemble_refusal` accepts.
    progress
        One progress bar (the first run's).
    checkpoints
        Each run's checkpoint path (or None), written as :func:`epmflow.simulate` writes
        it: every ``run.checkpoint_interval``, when the runs are stopped, at the end unless
        ``checkpoint_at_end=False``; :func:`epmflow.resume` continues each run on its own.
    threads
        Threads (lanes) the replicas are split over
        (:class:`~epmflow.steppers.ensemble.EnsembleLanes`); ``None``:
        :func:`~epmflow.steppers.ensemble.lane_count` (``run.fft_threads``, or the cores where
        it is 0, at most one per 8 replicas). The results do not depend on it.

    Raises
    ------
    ValueError
        They cannot be one ensemble (:func:`ensemble_refusal`'s line), before any step.
    DivergenceError
        A replica diverged (all stop; its message, with its Dataset).
    """
    configs = [_as_config(c) for c in configs]
    why = ensemble_refusal(configs)
    if why:
        raise ValueError(f"ensemble: {why}")
    checkpoints = list(checkpoints or [None] * len(configs))
    sims = [_build(c) for c in configs]
    for sim, ck in zip(sims, checkpoints, strict=True):
        check_output_paths(None, ck)
        check_run_length(sim, sim.config.run.t_end)
    ens = EnsembleLanes(sims, threads)
    trackers, recorders, ckps = [], [], []
    for r, (sim, ck) in enumerate(zip(sims, checkpoints, strict=True)):
        trs = build_trackers(sim, progress and r == 0)
        recs = [t for t in trs if hasattr(t, "to_dataset")]
        rc = sim.config.run
        ckp = None if ck is None else Checkpointer(
            ck, recs, rc.checkpoint_interval, rc.checkpoint_min_seconds, checkpoint_at_end,
            rc.checkpoint_wall_interval)
        guard = DivergenceGuard(sim.protocol.sample_interval(), ckp,
                                keep_seconds=max(1.0, 0.1 * rc.checkpoint_wall_interval))
        if ckp is not None:
            ckp.guard = guard
        recorders.append(recs)
        ckps.append(ckp)
        trackers.append(trs + ([ckp] if ckp is not None else []) + [guard])
    with contextlib.ExitStack() as stack:
        for ck in checkpoints:
            stack.enter_context(OutputLock({"checkpoint": ck}))
        stack.enter_context(ens)
        rc = sims[0].config.run
        outcomes = run_ensemble(ens, trackers, rc.t_end, rc.wall_time)
    datasets = []
    for sim, recs, ckp, outcome in zip(sims, recorders, ckps, outcomes, strict=True):
        ds = run_dataset(sim, recs, outcome)
        if ckp is not None and ckp.failures:
            ds.attrs["checkpoint_failures"] = len(ckp.failures)
        datasets.append(ds)
    for sim, ds in zip(sims, datasets, strict=True):
        if sim.diverged is not None:
            raise DivergenceError(sim.diverged, ds)
    return datasets


def run_ensemble(ens: EnsembleLanes, trackers: Sequence[Sequence], t_end: float,
                 wall_time: float | None = None) -> list[RunOutcome]:
    """Advance every replica of ``ens`` to ``t_end`` (or ``wall_time`` seconds), calling
    each replica's trackers at their intervals, as :func:`epmflow.simulation.run` does for
    one simulation (the same stop conditions: a signal or
    :func:`~epmflow.simulation.request_stop` stops all replicas; a divergence stops all).
    Returns each replica's :class:`~epmflow.simulation.RunOutcome` (its ``wall_seconds``:
    its share of the ensemble's time)."""
    sims = ens.sims
    end_step = int(math.floor(t_end / sims[0].dt + 1e-9))
    start_wall = _time.perf_counter()
    start_step = ens.step
    for sim, trs in zip(sims, trackers, strict=True):
        for tr in trs:
            tr.start(sim, end_step)
    due = [{id(tr): tr.next_step(ens.step) for tr in trs} for trs in trackers]
    reason = "t_end"
    chunk = 64
    signals = _Stop()
    with _SigintFlag(signals) as flag:
        try:
            while ens.step < end_step:
                target = min([end_step, ens.step + chunk]
                             + [d for dd in due for d in dd.values() if d is not None])
                t0 = _time.perf_counter()
                n = target - ens.step
                ens.advance(n)
                elapsed = _time.perf_counter() - t0
                chunk = next_chunk(chunk, elapsed)
                for sim, trs, dd in zip(sims, trackers, due, strict=True):
                    call_due(sim, trs, dd)
                stop = stop_reason(any(sim.diverged is not None for sim in sims),
                                   signals.interrupted, start_wall, wall_time)
                if stop is not None:
                    reason = stop
                    break
        finally:
            final = reason if ens.step >= end_step or reason != "t_end" else "error"
            share = (_time.perf_counter() - start_wall) / len(sims)
            outcomes = [RunOutcome(final, ens.step - start_step, share,
                                   flag.signum if reason == "interrupted" else None)
                        for _ in sims]
            for sim, trs, outcome in zip(sims, trackers, outcomes, strict=True):
                for tr in trs:
                    tr.finalize(sim, outcome)
    return outcomes


class _Stop:
    """What a signal sets during an ensemble's run (not a replica: a replica that takes
    steps on its own, :meth:`Ensemble.advance`, must take all of them)."""

    interrupted = False
