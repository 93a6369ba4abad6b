"""Running a sweep: here, on a LocalCluster or on any Dask scheduler; resumable.

Each run writes ``<name>.nc`` atomically when it finishes and ``<name>.ckpt.nc`` every
checkpoint interval while it runs. Running a sweep again skips the runs whose file exists
(and refuses one whose stored configuration differs from the sweep's), resumes those with a
checkpoint and starts the others. A run that raises is reported (one line on stderr, the
configuration and the traceback in ``<name>.error.txt``) and tried again up to ``[sweep]
retries`` times while the others go on. ``status.json`` in the folder says where every run
stands; it is rewritten atomically at every change.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..checkpoints import remove_checkpoint
from ..config import ConfigError
from .spec import RunSpec, Sweep

__all__ = ["run_sweep", "execute_run", "sweep_status", "local_client", "default_workers",
           "SweepResult", "SweepInterrupted", "STATUS_FILE"]

STATUS_FILE = "status.json"
_UNFINISHED = ("interrupted", "wall_time")
ENSEMBLE_MAX_SITES = 1 << 20
"""Blocks of all replicas together up to which runs here join one ensemble (more: several)."""


class SweepInterrupted(Exception):
    """The sweep was stopped by a signal; running it again continues it."""

    def __init__(self, signum: int, message: str):
        super().__init__(message)
        self.signum = signum


@dataclass
class SweepResult:
    """What :func:`run_sweep` did. ``values`` holds, by run name, each run's Dataset (or
    what ``reduce`` made of it) when the sweep has no folder or a ``reduce`` was given."""

    done: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    resumed: dict[str, int] = field(default_factory=dict)
    unfinished: list[str] = field(default_factory=list)  # stopped by run.wall_time
    values: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failed


# ----------------------------------------------------------------------------- one run
def _stored_config(path: Path):
    """The configuration a run file (output or checkpoint) was made with."""
    from ..io import dataset_config, file_attrs

    return dataset_config(file_attrs(path))


def damage(path: Path) -> str | None:
    """Why a run file (output or checkpoint) of a sweep cannot be used (one line: truncated,
    not netCDF, no configuration), or None if its configuration reads."""
    from ..io import first_line

    try:
        _stored_config(path)
    except Exception as err:  # noqa: BLE001 - whatever it is, it is damaged
        return f"{type(err).__name__}: {first_line(err)}"
    return None


def set_aside(path: Path) -> Path:
    """Move a damaged run file (and a checkpoint's data folder) aside, never deleting it:
    ``NAME.damaged`` (``NAME.damaged-2``, ... if taken). Returns the new path."""
    from ..checkpoints import data_dir

    k, target = 1, path.with_name(path.name + ".damaged")
    while target.exists():
        k += 1
        target = path.with_name(f"{path.name}.damaged-{k}")
    os.replace(path, target)
    folder = data_dir(path)
    if path.name.endswith(".ckpt.nc") and folder.is_dir():
        os.replace(folder, target.with_name(target.name + ".data"))
    return target


def execute_run(run: RunSpec, reduce: Callable | None = None,
                keep_checkpoint: bool = False) -> dict[str, Any]:
    """Do one run of a sweep (on a worker or here): resume it from its checkpoint if there is
    one, else start it; write its output when it finishes. Returns a small summary."""
    from ..api import resume, simulate
    from ..checkpoints import CheckpointError
    from ..io import dataset_config, file_attrs

    t0 = time.perf_counter()
    resumed_from = 0
    ck = run.checkpoint
    if ck is not None and ck.exists() and damage(ck) is not None:
        set_aside(ck)
    attrs = file_attrs(ck) if ck is not None and ck.exists() else None
    ds = None
    if attrs is not None and dataset_config(attrs) == run.config:
        try:
            ds = resume(ck, progress=False, checkpoint_at_end=keep_checkpoint)
            resumed_from = int(attrs["checkpoint_step"])
        except CheckpointError:  # damaged inside (checksum, segments): kept aside, redone
            set_aside(ck)
    if ds is None:
        ds = simulate(run.config, checkpoint=ck, progress=False,
                      checkpoint_at_end=keep_checkpoint)
    return _finish_run(run, ds, reduce, keep_checkpoint, resumed_from,
                       time.perf_counter() - t0)


def _finish_run(run: RunSpec, ds, reduce: Callable | None, keep_checkpoint: bool,
                resumed_from: int, wall_seconds: float) -> dict[str, Any]:
    """The summary of a run that returned ``ds``; its reduction and its output file."""
    from ..io import write_dataset

    reason = ds.attrs.get("stop_reason")
    summary = {"name": run.name, "status": reason if reason in _UNFINISHED else "done",
               "signal": ds.attrs.get("stop_signal"),
               "resumed_from_step": resumed_from, "steps": int(ds.attrs["steps_total"]),
               "wall_seconds": wall_seconds, "value": None}
    if summary["status"] != "done":
        return summary
    if reduce is not None:  # before the output: a run whose reduction fails is not done
        summary["value"] = reduce(ds)
    elif run.output is None:
        summary["value"] = ds
    if run.output is not None:
        write_dataset(ds, run.output)
        if run.checkpoint is not None and not keep_checkpoint:
            remove_checkpoint(run.checkpoint)
    return summary


# ----------------------------------------------------------------------------- executors
class _Here:
    """Runs tasks one after the other in this process (same interface as the Dask one)."""

    def __init__(self):
        self.queue: list[tuple[str, Callable, tuple]] = []

    def submit(self, key, fn, *args):
        self.queue.append((key, fn, args))

    def results(self) -> Iterator[tuple[str, Any, BaseException | None, str]]:
        while self.queue:
            yield self._one(self.queue.pop(0))

    @staticmethod
    def _one(task) -> tuple[str, Any, BaseException | None, str]:
        key, fn, args = task
        try:
            return key, fn(*args), None, ""
        except KeyboardInterrupt:
            raise
        except Exception as err:  # a failed run is reported, the others go on
            return key, None, err, traceback.format_exc()


    def stop(self):
        pass


class _HereEnsembles(_Here):
    """As :class:`_Here`, but runs that start afresh (no checkpoint to resume) whose
    configurations differ only by their seed or material scalars go together, as one
    ensemble (:func:`epmflow.ensemble.simulate_ensemble`; each run keeps its checkpoint and
    its output); the others, and a group the ensemble refuses, one after the other. A
    failed ensemble reports each of its runs failed (a retry runs it alone)."""

    def __init__(self):
        super().__init__()
        self.failed: set[str] = set()  # runs of a failed ensemble: retried alone

    def results(self):
        from ..ensemble import ensemble_key, ensemble_refusal

        while self.queue:
            task = self.queue.pop(0)
            group, rest = [task], []
            first = _alone(task, self.failed)
            if first is not None:
                key = ensemble_key(first.config)
                lat = first.config.lattice
                most = max(2, ENSEMBLE_MAX_SITES // (lat.lx * lat.ly))
                for other in self.queue:
                    run = _alone(other, self.failed)
                    same = (len(group) < most and run is not None
                            and ensemble_key(run.config) == key)
                    (group if same else rest).append(other)
            if len(group) > 1 and ensemble_refusal([t[2][0].config for t in group]) is None:
                self.queue = rest
                yield from self._ensemble(group)
            else:
                yield self._one(task)

    def _ensemble(self, group):
        from ..ensemble import simulate_ensemble

        runs = [t[2][0] for t in group]
        t0 = time.perf_counter()
        try:
            datasets = simulate_ensemble([r.config for r in runs],
                                         checkpoints=[r.checkpoint for r in runs],
                                         checkpoint_at_end=group[0][2][2])
        except KeyboardInterrupt:
            raise
        except Exception as err:
            tb = traceback.format_exc()
            self.failed.update(r.name for r in runs)
            for task in group:
                yield task[0], None, err, tb
            return
        share = (time.perf_counter() - t0) / len(runs)
        for task, ds in zip(group, datasets, strict=True):
            _, _, (run, reduce, keep) = task
            try:
                yield task[0], _finish_run(run, ds, reduce, keep, 0, share), None, ""
            except KeyboardInterrupt:
                raise
            except Exception as err:
                yield task[0], None, err, traceback.format_exc()


def _alone(task, failed: set[str]):
    """The run of a queued task that may join an ensemble (``execute_run`` of a run that
    starts afresh: no checkpoint to resume; not of an ensemble that failed), or None."""
    _, fn, args = task
    run = args[0]
    fresh = run.checkpoint is None or not run.checkpoint.exists()
    return run if fn is execute_run and fresh and run.name not in failed else None


class _Dask:
    def __init__(self, client):
        from dask.distributed import as_completed

        from ..simulation import clear_stop

        self.client = client
        self.ac = as_completed([])
        self.futures: set = set()
        client.run(clear_stop)  # (workers of an earlier, stopped sweep)

    def submit(self, key, fn, *args):
        fut = self.client.submit(fn, *args, key=key, pure=False)
        self.futures.add(fut)
        self.ac.add(fut)

    def stop(self, timeout: float = 120.0):
        """Ask every worker's runs to checkpoint and stop, and wait for them (a second
        Ctrl-C stops waiting)."""
        from dask.distributed import wait

        from ..simulation import request_stop

        pending = [f for f in self.futures if not f.done()]
        if not pending:
            return
        print(f"sweep: stopping {len(pending)} run(s) on the workers (they write their "
              "checkpoints)...", file=sys.stderr)
        self.client.run(request_stop)
        wait(pending, timeout=timeout)

    def results(self):
        for fut in self.ac:
            self.futures.discard(fut)
            try:
                yield fut.key, fut.result(), None, ""
            except Exception as err:
                tb = "".join(traceback.format_tb(fut.traceback())) if fut.traceback() else ""
                yield fut.key, None, err, tb + f"{type(err).__name__}: {err}\n"
            finally:
                fut.release()


def default_workers() -> int:
    """Local workers of a sweep without ``--workers``: one per core that this process may use
    (:func:`epmflow.propagators.fft.available_cores`, the count the FFT threads and the
    ensemble's lanes use: the CPU affinity and a cgroup CPU quota, as a batch system's
    allocation or a container sets them, not the node's ``os.cpu_count()``, which on a
    4-core allocation of a 128-core node would start 128 workers on 4 cores)."""
    from ..propagators.fft import available_cores

    return available_cores()


@contextlib.contextmanager
def local_client(n_workers: int | None = None) -> Iterator[Any]:
    """A ``dask.distributed`` LocalCluster of single-threaded worker processes (default:
    :func:`default_workers`, one per core this process may use), with the workers'
    statistical profiler off: sampling the running task's stack every 10 ms made the runs
    25-50 % slower (docs/sweeps.md)."""
    import dask
    from dask.distributed import Client, LocalCluster

    with dask.config.set({"distributed.worker.profile.enabled": False}):
        cluster = LocalCluster(n_workers=n_workers or default_workers(),
                               threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


@contextlib.contextmanager
def _executor(client, workers: int | None, scheduler: str | None, ensemble: bool = False):
    if client is not None:
        yield _Dask(client)
    elif scheduler is not None:
        from dask.distributed import Client

        with Client(scheduler) as c:
            yield _Dask(c)
    elif workers == 1:
        yield _HereEnsembles() if ensemble else _Here()
    else:
        with local_client(workers) as c:
            yield _Dask(c)


@contextlib.contextmanager
def _sigterm_as_sigint(seen: list[int]):
    """SIGTERM (and SIGUSR1, sent ahead of a batch time limit) act like Ctrl-C: the run in
    this process checkpoints, the local cluster is shut down."""
    if sys.platform == "win32" or not _main_thread():
        yield
        return
    signals = [signal.SIGTERM, signal.SIGUSR1]
    old = {s: signal.getsignal(s) for s in signals}

    def handler(signum, frame):
        seen.append(signum)
        if callable(signal.getsignal(signal.SIGINT)):
            signal.raise_signal(signal.SIGINT)
        else:  # SIGINT ignored (a job started with `&` or nohup inherits that): Ctrl-C anyway
            raise KeyboardInterrupt

    for s in signals:
        signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


# ----------------------------------------------------------------------------- status
class _Status:
    def __init__(self, sweep: Sweep):
        self.sweep = sweep
        self.path = sweep.folder / STATUS_FILE if sweep.folder is not None else None
        self.runs = {r.name: {"state": "pending", "seed": r.seed, "seed_index": r.seed_index,
                              "point": r.point, "attempts": 0} for r in sweep.runs}

    def set(self, name: str, **fields):
        self.runs[name].update(fields)
        self.write()

    def counts(self) -> dict[str, int]:
        return _counts(r["state"] for r in self.runs.values())

    def write(self, finished: bool = False):
        if self.path is None:
            return
        doc = {"sweep": self.sweep.describe(), "pid": None if finished else os.getpid(),
               "host": socket.gethostname(), "updated": time.strftime("%Y-%m-%dT%H:%M:%S"),
               "counts": self.counts(), "runs": self.runs}
        tmp = self.path.with_name(f".{STATUS_FILE}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(doc, indent=1))
        os.replace(tmp, self.path)


def _counts(states) -> dict[str, int]:
    out = dict.fromkeys(("done", "running", "failed", "pending", "damaged"), 0)
    for state in states:
        out[state] += 1
    return out


def _read_status(folder: Path) -> dict:
    try:
        return json.loads((folder / STATUS_FILE).read_text())
    except (OSError, ValueError):
        return {}


def _alive(pid, host) -> bool:
    if not pid or host != socket.gethostname():
        return False
    try:
        os.kill(int(pid), 0)
    except (OSError, ValueError):
        return False
    return True


def sweep_status(sweep: Sweep) -> dict[str, Any]:
    """Where every run stands, from the files in the sweep's folder: ``done`` (its file
    exists and reads), ``damaged`` (its file or checkpoint exists but does not read: the next
    ``sweep run`` sets it aside and runs it again), ``running`` (a live sweep process has
    it), ``failed`` (its attempts are spent), ``pending`` (of which ``resumable``: with a
    checkpoint). Returns counts, per-run states and ``damage`` (why, per damaged run)."""
    if sweep.folder is None:
        raise ValueError("a sweep without a folder has no status")
    doc = _read_status(sweep.folder)
    live = _alive(doc.get("pid"), doc.get("host"))
    known = doc.get("runs", {})
    states, damaged = {}, {}
    for r in sweep.runs:
        prev = known.get(r.name, {}).get("state")
        why = damage(r.output) if r.output.exists() else None
        if why is None and not (r.output.exists() or (prev == "running" and live)) \
                and r.checkpoint.exists():
            why = damage(r.checkpoint)
            why = why and f"checkpoint {r.checkpoint.name}: {why}"
        if why is not None:
            states[r.name] = "damaged"
            damaged[r.name] = why
        elif r.output.exists():
            states[r.name] = "done"
        elif prev == "running" and live:
            states[r.name] = "running"
        elif prev == "failed":
            states[r.name] = "failed"
        else:
            states[r.name] = "pending"
    counts = _counts(states.values())
    resumable = sum(1 for r in sweep.runs if states[r.name] == "pending"
                    and r.checkpoint.exists())
    return {"counts": counts, "resumable": resumable, "runs": states, "damage": damaged,
            "driver_alive": live, "errors": {k: v.get("error") for k, v in known.items()
                                             if v.get("error")}}


# ----------------------------------------------------------------------------- the driver
def _prepare_folder(sweep: Sweep, overwrite: bool) -> tuple[list[RunSpec], list[str]]:
    folder = sweep.folder
    folder.mkdir(parents=True, exist_ok=True)
    doc = _read_status(folder)
    if _alive(doc.get("pid"), doc.get("host")) and doc.get("pid") != os.getpid():
        raise ConfigError(f"{folder}: another sweep process (pid {doc['pid']}) is running "
                          "this folder")
    for tmp in folder.glob(".*.tmp"):  # left by a process that was killed mid-write
        tmp.unlink(missing_ok=True)
    todo, done = [], []
    for run in sweep.runs:
        if run.output.exists() and damage(run.output) is not None:
            set_aside(run.output)  # (a damaged output: kept aside, the run done again)
        if run.checkpoint.exists() and damage(run.checkpoint) is not None:
            set_aside(run.checkpoint)
        if run.output.exists():
            if overwrite:
                run.output.unlink()
            else:
                stored = _stored_config(run.output)
                if stored != run.config:
                    raise ConfigError(f"{run.output}: exists with a different configuration; "
                                      "remove it, use --overwrite or another [sweep] output")
                done.append(run.name)
                continue
        if run.checkpoint.exists() and (overwrite or _stored_config(run.checkpoint)
                                        != run.config):
            remove_checkpoint(run.checkpoint)
        todo.append(run)
    (folder / "sweep.toml").write_text(sweep.to_toml())
    return todo, done


def run_sweep(sweep: Sweep, client=None, workers: int | None = None,
              scheduler: str | None = None, progress: bool = True,
              reduce: Callable | None = None, overwrite: bool = False,
              ensemble: bool = False) -> SweepResult:
    """Run every unfinished run of ``sweep``.

    Parameters
    ----------
    client, scheduler, workers
        Where the runs go: an existing ``dask.distributed.Client``; or the address of a Dask
        scheduler (a cluster); or a LocalCluster of ``workers`` single-threaded processes
        (``None``: one per core); ``workers=1`` runs them here, one after the other.
    reduce
        Optional function of a run's Dataset, evaluated where the run ran; its results are
        returned in ``SweepResult.values`` (the flow curve keeps only its statistics).
    overwrite
        Redo runs whose file exists.
    ensemble
        Run here (``workers=1``): runs that start afresh and differ only by their seed or
        material scalars go as one ensemble (:mod:`epmflow.ensemble`: one batched FFT and
        one compiled pass per step for all of them; checkpoints and outputs per run), the
        others one by one.

    Raises :class:`SweepInterrupted` on Ctrl-C, SIGTERM or SIGUSR1, after the runs here have
    written their checkpoints and the status file says where each run stands.
    """
    from tqdm.auto import tqdm

    result = SweepResult()
    status = _Status(sweep)
    if sweep.folder is not None:
        todo, result.skipped = _prepare_folder(sweep, overwrite)
        for name in result.skipped:
            status.runs[name]["state"] = "done"
    else:
        todo = list(sweep.runs)
    by_key: dict[str, RunSpec] = {}
    attempts: dict[str, int] = {}
    keep = sweep.table.keep_checkpoints
    seen: list[int] = []
    bar = tqdm(total=len(sweep.runs), initial=len(result.skipped), desc="sweep", unit="run",
               disable=not progress, leave=False)
    try:
        with _sigterm_as_sigint(seen), _executor(client, workers, scheduler,
                                                 ensemble) as ex:
            def submit(run: RunSpec):
                attempts[run.name] = attempts.get(run.name, 0) + 1
                key = f"epmflow-{run.name}-{attempts[run.name]}-{os.getpid()}"
                by_key[key] = run
                status.runs[run.name].update(state="running", attempts=attempts[run.name])
                ex.submit(key, execute_run, run, reduce, keep)

            for run in todo:
                submit(run)
            status.write()
            try:
                _drive(sweep, ex, submit, by_key, attempts, status, result, bar, seen)
            except KeyboardInterrupt:
                try:
                    ex.stop()
                except KeyboardInterrupt:
                    pass
                raise
    except KeyboardInterrupt:
        for r in status.runs.values():
            if r["state"] == "running":
                r["state"] = "pending"
        status.write(finished=True)
        signum = seen[0] if seen else signal.SIGINT
        raise SweepInterrupted(signum, f"sweep interrupted ({signal.Signals(signum).name}): "
                               f"{len(result.done) + len(result.skipped)} of "
                               f"{len(sweep.runs)} runs done; run the same sweep again to "
                               "continue") from None
    finally:
        bar.close()
    status.write(finished=True)
    return result


def _drive(sweep, ex, submit, by_key, attempts, status, result, bar, seen) -> None:
    """Collect results as they come; resubmit failed runs within their retries."""
    for key, out, err, tb in ex.results():
        run = by_key.pop(key)
        if err is None and out["status"] == "interrupted":
            status.set(run.name, state="pending")
            if out.get("signal"):
                seen.append(int(getattr(signal, out["signal"])))
            raise KeyboardInterrupt
        if err is None and out["status"] == "wall_time":  # its budget: resumable, not failed
            status.set(run.name, state="pending", error="stopped by run.wall_time")
            result.unfinished.append(run.name)
            continue
        if err is None:
            result.done.append(run.name)
            if out["resumed_from_step"]:
                result.resumed[run.name] = out["resumed_from_step"]
            if out["value"] is not None:
                result.values[run.name] = out["value"]
            status.set(run.name, state="done", error=None,
                       resumed_from_step=out["resumed_from_step"],
                       wall_seconds=round(out["wall_seconds"], 3))
            bar.update(1)
            continue
        line = f"{type(err).__name__}: {err}".splitlines()[0]
        _report_failure(sweep, run, attempts[run.name], tb or line)
        if attempts[run.name] <= sweep.table.retries:
            print(f"sweep: {run.name} failed ({line}); attempt "
                  f"{attempts[run.name] + 1} of {sweep.table.retries + 1}",
                  file=sys.stderr)
            submit(run)
            status.set(run.name, error=line)
        else:
            print(f"sweep: {run.name} failed after {attempts[run.name]} attempt(s): "
                  f"{line}", file=sys.stderr)
            result.failed[run.name] = line
            status.set(run.name, state="failed", error=line)
            bar.update(1)


def _report_failure(sweep: Sweep, run: RunSpec, attempt: int, text: str) -> None:
    if sweep.folder is None:
        return
    path = sweep.folder / f"{run.name}.error.txt"
    with open(path, "a") as fh:
        fh.write(f"# attempt {attempt}, {time.strftime('%Y-%m-%dT%H:%M:%S')}\n"
                 f"# configuration:\n{run.config.to_toml()}\n# traceback:\n{text}\n")
