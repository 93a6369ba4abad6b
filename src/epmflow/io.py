"""Datasets and files: attributes every output carries, atomic netCDF writes, checkpoints.

All outputs are :class:`xarray.Dataset` objects written with the ``h5netcdf`` engine. Every
variable carries ``units`` and ``long_name``; ``attrs`` hold the full configuration (TOML), the
seed and the versions of the packages that produced the data. Files are written to a temporary
name in the target directory and renamed, so a reader never sees a partial file.

Model units: stresses in ``sigma_y``, times in ``tau``, lengths in block sizes ``a``.
"""

from __future__ import annotations

import contextlib
import os
import platform
import socket
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from .config import Config

__all__ = [
    "package_versions",
    "standard_attrs",
    "write_dataset",
    "open_dataset",
    "lattice_coords",
    "atomic_path",
    "write_bytes",
    "OutputWriteError",
    "OutputPathError",
    "check_output_paths",
    "check_free_space",
    "check_replace",
    "check_output",
    "sweep_folder_of",
    "OutputLock",
]


def package_versions() -> dict[str, str]:
    """Versions of the packages that shape the numbers."""
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("epmflow", "numpy", "scipy", "numba", "pyfftw", "xarray", "h5netcdf"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = "absent"
    return out


def standard_attrs(config: Config, kind: str, **extra: Any) -> dict[str, Any]:
    """Attributes of every output: kind, configuration, seed, versions, conventions."""
    attrs: dict[str, Any] = {
        "title": f"epmflow {kind}",
        "kind": kind,
        "model": "Nicolas & Barrat, Soft Matter 2013 (tensorial elastoplastic lattice model)",
        "config_toml": config.to_toml(),
        "seed": int(config.run.seed),
        "units_note": "model units: stress in sigma_y, time in tau, length in block size a",
        "Conventions": "CF-1.8",
    }
    for name, version in package_versions().items():
        attrs[f"version_{name}"] = version
    attrs.update(extra)
    return attrs


def lattice_coords(ly: int, lx: int) -> dict[str, xr.DataArray]:
    """Block-centre coordinates ``y = j + 1/2``, ``x = i + 1/2``."""
    return {
        "y": xr.DataArray(np.arange(ly) + 0.5, dims="y",
                          attrs={"units": "a", "long_name": "block centre, gradient direction"}),
        "x": xr.DataArray(np.arange(lx) + 0.5, dims="x",
                          attrs={"units": "a", "long_name": "block centre, flow direction"}),
    }


def _check_metadata(ds: xr.Dataset) -> None:
    for name, var in {**ds.data_vars, **ds.coords}.items():
        missing = [k for k in ("units", "long_name") if k not in var.attrs]
        if missing:
            raise ValueError(f"variable {name!r} lacks {', '.join(missing)}")


class OutputPathError(ValueError):
    """An output path that cannot be written; the message is one line naming it."""


def _check_writable_place(role: str, path: Path) -> None:
    """``path`` is no directory and its nearest existing parent is a writable directory
    (:class:`OutputPathError` naming ``role`` otherwise)."""
    if path.is_dir():
        raise OutputPathError(f"{role} {path}: is a directory")
    parent = _existing_parent(path)
    if not parent.is_dir():
        raise OutputPathError(f"{role} {path}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputPathError(f"{role} {path}: cannot write in {parent} (permission denied "
                              "or read-only file system)")


def check_output_paths(output=None, checkpoint=None, inputs=()) -> None:
    """Check, before any compute, that the output and checkpoint paths can be written: not a
    directory, the nearest existing parent a writable directory, output and checkpoint not
    the same file and neither one an input file (a configuration, the checkpoint resumed
    from as the output). Raises :class:`OutputPathError`."""
    paths = [(role, Path(p)) for role, p in (("output", output), ("checkpoint", checkpoint))
             if p is not None]
    for role, path in paths:
        _check_writable_place(role, path)
        if path.exists() and not os.access(path, os.W_OK):
            raise OutputPathError(f"{role} {path}: the file is not writable")
    resolved = {role: path.resolve() for role, path in paths}
    if len(resolved) == 2 and resolved["output"] == resolved["checkpoint"]:
        raise OutputPathError(f"output {output}: is also the checkpoint; choose another -o")
    for p in inputs:
        if p is not None and resolved.get("output") == Path(p).resolve():
            raise OutputPathError(f"output {output}: would overwrite the input {p}")


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def sweep_folder_of(path: str | Path) -> Path | None:
    """The sweep folder ``path`` lies in (its folder holds the ``status.json`` of an
    ``epmflow sweep run``), or None."""
    import json

    folder = Path(path).parent
    status = folder / "status.json"
    if not status.is_file():
        return None
    try:
        doc = json.loads(status.read_text())
    except (OSError, ValueError):
        return None
    return folder if isinstance(doc, dict) and "runs" in doc and "sweep" in doc else None


def check_output(path, overwrite: bool = False, inputs=(), role: str = "output",
                 exists_rule: bool = True) -> Path:
    """The one output rule of every command that writes a file (issue 22), checked before
    any compute; raises :class:`OutputPathError` (one line naming the path).

    Refused: an empty path; a directory; a path whose nearest existing parent is not a
    writable directory; one of the command's ``inputs`` (the same file, also through a
    link; even with ``overwrite``); a file in a sweep's folder (:func:`sweep_folder_of`;
    even with ``overwrite``: ``epmflow sweep run`` owns it); an existing file, unless
    ``overwrite`` (``exists_rule=False``: the caller applies its own, as ``run`` and
    ``resume`` do with :func:`check_replace`). Returns ``path`` as a :class:`Path`."""
    if path is None or str(path).strip() == "":
        raise OutputPathError(f"{role} {str(path)!r}: an empty path; give a file name")
    path = Path(path)
    other = "another --checkpoint" if role == "checkpoint" else "another -o"
    _check_writable_place(role, path)
    for p in inputs:
        if p is not None and str(p) != "" and _same_file(path, Path(p)):
            raise OutputPathError(f"{role} {path}: is an input of this command ({p}); it is "
                                  f"never replaced, even with --overwrite; choose {other}")
    folder = sweep_folder_of(path)
    if folder is not None:
        raise OutputPathError(f"{role} {path}: is in the sweep folder {folder}, which epmflow "
                              "sweep run owns; write elsewhere (even with --overwrite)")
    if exists_rule and path.exists() and not overwrite:
        raise OutputPathError(f"{role} {path}: exists; use --overwrite or {other}")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputPathError(f"{role} {path}: the file is not writable")
    return path


def _process_start(pid: int) -> str | None:
    """When process ``pid`` started (Linux: field 22 of /proc/PID/stat), to tell a live
    owner from a later process that reuses its pid; None where unknown."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
        return text.rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _lock_owner_alive(info: dict) -> bool | None:
    """Whether the process that wrote a lock is alive: True, False, or None where it cannot
    be told (another host)."""
    if info.get("host") != socket.gethostname():
        return None
    try:
        pid = int(info["pid"])
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        pass
    except (KeyError, TypeError, ValueError, OSError):
        return False  # (an unreadable lock of this host: not a live owner's)
    start = info.get("start")
    return start is None or _process_start(pid) in (None, start)


class OutputLock:
    """Exclusive claim of a run's output and checkpoint paths while it runs (issue 22):
    a lock file ``PATH.lock`` beside each, made with ``O_CREAT | O_EXCL`` (atomic, also on
    NFS and other shared file systems), holding the host, pid and start time of its owner,
    removed when the run ends, whatever way. A second run on the same path is refused at
    once (:class:`OutputPathError`); a lock whose process is gone (SIGKILL, a node that
    rebooted) is recognised on its host and taken over; one of another host is reported
    with its owner (delete the lock file if that run is gone).

    ``paths``: ``{role: path}`` (``None`` paths are skipped)."""

    def __init__(self, paths: dict[str, Any]):
        self.paths = {role: Path(p) for role, p in paths.items() if p is not None}
        self.held: list[tuple[Path, str]] = []

    @staticmethod
    def lock_file(path: str | Path) -> Path:
        path = Path(path)
        return path.with_name(path.name + ".lock")

    def __enter__(self):
        try:
            for role, path in self.paths.items():
                self._claim(role, path)
        except BaseException:
            self.release()
            raise
        return self

    def __exit__(self, *exc):
        self.release()

    def _claim(self, role: str, path: Path) -> None:
        import json

        lock = self.lock_file(path)
        if any(lock == held for held, _ in self.held):
            return
        me = {"host": socket.gethostname(), "pid": os.getpid(),
              "start": _process_start(os.getpid()), "time": _now(), "path": str(path)}
        text = json.dumps(me)
        lock.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(3):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    info = json.loads(lock.read_text())
                except (OSError, ValueError):
                    info = {}
                if not isinstance(info, dict):
                    info = {}
                alive = _lock_owner_alive(info) if info else False
                if alive is False:  # stale: its process is gone
                    lock.unlink(missing_ok=True)
                    continue
                where = f"pid {info.get('pid')} on {info.get('host')}"
                since = f" since {info['time']}" if info.get("time") else ""
                gone = "" if alive else " (if that run is gone, delete the lock file)"
                raise OutputPathError(f"{role} {path}: in use by another run ({where}{since}, "
                                      f"lock file {lock}){gone}; wait for it or choose "
                                      "another path") from None
            except OSError as err:
                raise OutputPathError(f"{role} {path}: cannot make the lock file {lock} "
                                      f"({err.strerror or first_line(err)})") from None
            with os.fdopen(fd, "w") as fh:
                fh.write(text)
            self.held.append((lock, text))
            return
        raise OutputPathError(f"{role} {path}: could not claim it (lock file {lock} keeps "
                              "being replaced)")

    def release(self) -> None:
        """Remove the lock files this claim made (and still owns)."""
        for lock, text in self.held:
            try:
                if lock.read_text() == text:
                    lock.unlink()
            except OSError:
                pass
        self.held = []


def _now() -> str:
    import time

    return time.strftime("%Y-%m-%dT%H:%M:%S")


_RUN_LENGTH = ("t_end", "max_steps", "wall_time", "progress", "checkpoint_interval",
               "checkpoint_min_seconds", "checkpoint_wall_interval")


def same_run(a: Config, b: Config) -> bool:
    """Whether two configurations describe the same run, up to how long it goes and how it
    is checkpointed (``run.t_end``, ``max_steps``, ``wall_time``, the checkpoint options)."""
    da, db = a.model_dump(), b.model_dump()
    for d in (da, db):
        for k in _RUN_LENGTH:
            d["run"].pop(k, None)
    return da == db


def check_replace(output, checkpoint, config: Config, t_end: float | None = None,
                  resuming: bool = False) -> None:
    """Refuse (:class:`OutputPathError`), before any compute, to replace results: an
    existing output by a new run (a resume may replace the output of the same run when it
    goes at least as far), an existing checkpoint by a new run (resume it instead)."""
    if output is not None and Path(output).exists():
        try:
            attrs = file_attrs(output)
            old = dataset_config(attrs)
        except Exception:  # noqa: BLE001 - whatever it is, it is not ours to replace
            raise OutputPathError(f"output {output}: exists and is not an epmflow output; "
                                  "use --overwrite or another -o") from None
        done = "a finished" if attrs.get("stop_reason") in ("t_end", "max_steps") else \
            "an unfinished"
        told = float(attrs.get("time_final", 0.0))
        if not resuming:
            raise OutputPathError(f"output {output}: exists ({done} run to t = {told:g}); "
                                  "use --overwrite or another -o")
        if not same_run(old, config):
            raise OutputPathError(f"output {output}: exists with a different configuration; "
                                  "use --overwrite or another -o")
        if t_end is not None and told > float(t_end) * (1 + 1e-12):
            raise OutputPathError(f"output {output}: holds a longer run (to t = {told:g}) "
                                  f"than this one (to t = {float(t_end):g}); use --overwrite "
                                  "or another -o")
    if not resuming and checkpoint is not None and Path(checkpoint).exists():
        try:
            step = file_attrs(checkpoint).get("checkpoint_step", "?")
        except Exception:  # noqa: BLE001
            step = "?"
        raise OutputPathError(f"checkpoint {checkpoint}: exists (step {step} of an earlier "
                              f"run); continue it with `epmflow resume {checkpoint}` or use "
                              "--overwrite")


def _existing_parent(path: Path) -> Path:
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    return parent


def check_free_space(needs: dict) -> None:
    """Refuse (:class:`OutputPathError`), before any compute, paths whose file system has
    less free space than the bytes they are expected to need (``{path: bytes}``; paths on
    one file system add up; ``None`` paths are skipped)."""
    import shutil

    by_dev: dict[int, list] = {}
    for path, size in needs.items():
        if path is None:
            continue
        parent = _existing_parent(Path(path))
        entry = by_dev.setdefault(parent.stat().st_dev, [parent, 0, []])
        entry[1] += int(size)
        entry[2].append(str(path))
    for parent, size, paths in by_dev.values():
        free = shutil.disk_usage(parent).free
        if size > free:
            raise OutputPathError(f"{' and '.join(paths)}: the run needs about "
                                  f"{_mb(size)} on {parent}, {_mb(free)} free")


def _mb(n: int) -> str:
    return f"{n / 2**20:.3g} MiB"


_TMP_SUFFIX = ".tmp"


def _tmp_prefix(path: Path) -> str:
    return f".{path.name}.{socket.gethostname()}-{os.getpid()}."


def remove_stale_temporaries(folder: str | Path, name: str | None = None) -> None:
    """Remove the temporary files of writes killed before their rename (SIGKILL, a power
    cut): ``.NAME.HOST-PID.*.tmp`` of this host whose process is gone."""
    host = socket.gethostname()
    folder = Path(folder)
    for p in folder.glob(f".{name or '*'}.{host}-*{_TMP_SUFFIX}"):
        try:
            pid = int(p.name.rsplit(f"{host}-", 1)[1].split(".", 1)[0])
        except (IndexError, ValueError):
            continue
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            p.unlink(missing_ok=True)
        except PermissionError:  # alive, another user's
            pass


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """A temporary path beside ``path`` that becomes ``path`` (rename) if the block
    succeeds; on failure it is removed and ``path`` is left as it was. Temporaries of
    earlier writes of ``path`` killed before their rename are removed first."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path.parent, path.name)
    fd, tmp = tempfile.mkstemp(prefix=_tmp_prefix(path), suffix=_TMP_SUFFIX, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def first_line(err: BaseException) -> str:
    """The first line of an exception's message (its type's name when it has none)."""
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


class OutputWriteError(OSError):
    """A file that could not be written (full disk, quota, I/O error); the previous file
    of that name is unchanged. The message is one line naming the file and the cause
    (``errno`` is the cause's)."""

    def __init__(self, errno: int | None, message: str):
        super().__init__(message)
        self.errno = errno

    def __str__(self) -> str:
        return self.args[0]


def write_bytes(data, path: str | Path) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename); a failure
    (:class:`OutputWriteError`) leaves any previous file of that name unchanged."""
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
    except OSError as err:
        cause = err.strerror or first_line(err)
        raise OutputWriteError(err.errno, f"could not write {path}: {cause} (any previous "
                                          "file of that name is unchanged)") from err
    return path


def write_dataset(ds: xr.Dataset, path: str | Path, encoding: dict | None = None) -> Path:
    """Write ``ds`` to netCDF (h5netcdf) atomically: the file is made in memory, then
    written to a temporary file with plain writes and renamed. A failed write (a full disk,
    a quota: :class:`OutputWriteError`) is an ordinary error that leaves any previous file
    of that name unchanged (HDF5 never writes to the failing disk: when it did, a full disk
    crashed the process); the price is the file's size in memory once more while it is
    written."""
    _check_metadata(ds)
    return write_bytes(netcdf_bytes(ds, encoding), path)


def netcdf_bytes(ds: xr.Dataset, encoding: dict | None = None):
    """``ds`` as a netCDF file (h5netcdf) in memory."""
    import sys

    if "dask" not in sys.modules:
        return ds.to_netcdf(engine="h5netcdf", encoding=encoding)
    import dask

    # on a Dask worker xarray would take a distributed lock named after the target, which
    # for a file in memory does not exist: the data are in memory, no scheduler is needed
    with dask.config.set(scheduler="synchronous"):
        return ds.to_netcdf(engine="h5netcdf", encoding=encoding)


def dataset_config(attrs) -> Config:
    """The configuration an epmflow file was made with, from its attributes (a Dataset's
    ``attrs`` or the mapping of a file opened with h5netcdf). Files record every field; one
    whose ``[channel]`` table has no ``wall_kernel`` was made before that field existed, with
    the lattice wall kernel, which it keeps (a checkpoint resumes as it ran)."""
    import tomllib

    data = tomllib.loads(attrs["config_toml"])
    channel = data.get("channel")
    if isinstance(channel, dict) and "wall_kernel" not in channel:
        channel["wall_kernel"] = "lattice"
    return Config.model_validate(data)


def file_attrs(path: str | Path) -> dict[str, Any]:
    """The global attributes of a netCDF file, without reading its variables."""
    import h5netcdf

    with h5netcdf.File(path, "r") as f:
        return dict(f.attrs)


def open_dataset(path: str | Path) -> xr.Dataset:
    """Open an epmflow netCDF file fully into memory (the file is closed afterwards)."""
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()
