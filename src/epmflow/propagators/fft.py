"""Planned real-to-complex FFTs of stacks of lattice fields.

Two backends share one small interface (:class:`RealFFT`): ``pyfftw`` (planned transforms,
optionally threaded; the default where it imports) and ``scipy`` (``scipy.fft``, the fallback).
Buffers are allocated once; ``forward`` transforms ``real`` into ``spec`` and ``backward``
transforms ``spec`` back into ``real`` *without* the 1/N normalisation (callers fold it into
their multipliers, which saves one pass over the data).

Determinism. FFTW's ``MEASURE`` planner picks algorithms by timing, so two processes can pick
different plans and round differently. To keep "same seed, same result" and bit-exact restarts,
the plans' wisdom is kept: :func:`export_wisdom` returns it (checkpoints store it) and
:func:`import_wisdom` loads it before planning; a per-user cache file makes later processes on
the same machine reuse the first one's plans.

Safety. Wisdom is data, never code: it is stored as the text FFTW exports (three byte strings,
framed by their lengths, :func:`encode_wisdom`), and nothing read from a file or a cache is
ever unpickled. Wisdom in the form of epmflow 0.3 and before (a pickle, in checkpoints and in
the ``.pkl`` cache) is not read at all: a resume then plans afresh (or from the cache).
"""

from __future__ import annotations

import os
import platform
import threading
from pathlib import Path

import numpy as np

try:  # pragma: no cover - import guard
    import pyfftw

    HAVE_PYFFTW = True
except ImportError:  # pragma: no cover
    pyfftw = None
    HAVE_PYFFTW = False

__all__ = [
    "RealFFT",
    "available_cores",
    "cgroup_cpu_limit",
    "available_backends",
    "default_backend",
    "export_wisdom",
    "import_wisdom",
    "encode_wisdom",
    "decode_wisdom",
]

_MAGIC = b"epmflow-fftw-wisdom-1\n"
"""The first bytes of wisdom as :func:`encode_wisdom` writes it (a pickle starts with
``0x80``: never read)."""

_LOCK = threading.Lock()
_WISDOM_LOADED = False


def available_backends() -> list[str]:
    """Names of the FFT backends that import here, best first."""
    return (["pyfftw"] if HAVE_PYFFTW else []) + ["scipy"]


def default_backend() -> str:
    """The best available backend (``pyfftw`` where it imports, else ``scipy``)."""
    return available_backends()[0]


def _cache_file() -> Path:
    root = os.environ.get("EPMFLOW_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "epmflow"
    )
    return Path(root) / f"fftw-wisdom-{platform.machine()}.wisdom"


def encode_wisdom(parts) -> bytes:
    """FFTW's wisdom (``pyfftw.export_wisdom()``: three byte strings, for double, single
    and long double) as one byte string: a magic line, then each part after its length
    (8 bytes, little endian). Empty for no parts."""
    if not parts:
        return b""
    out = [_MAGIC]
    for part in parts:
        part = bytes(part)
        out += [len(part).to_bytes(8, "little"), part]
    return b"".join(out)


def decode_wisdom(blob: bytes) -> tuple[bytes, ...] | None:
    """The parts of wisdom written by :func:`encode_wisdom`; ``None`` for empty input or
    anything else (a pickle of an older epmflow is data not to read: ``None``). Raises
    :class:`ValueError` for a blob that starts as ours but is malformed."""
    if not blob or not blob.startswith(_MAGIC):
        return None
    parts, i = [], len(_MAGIC)
    while i < len(blob):
        if i + 8 > len(blob):
            raise ValueError("FFTW wisdom: truncated")
        n = int.from_bytes(blob[i:i + 8], "little")
        i += 8
        if i + n > len(blob):
            raise ValueError("FFTW wisdom: truncated")
        parts.append(blob[i:i + n])
        i += n
    if len(parts) != 3:
        raise ValueError(f"FFTW wisdom: {len(parts)} parts, expected 3")
    return tuple(parts)


def _load_cached_wisdom() -> None:
    global _WISDOM_LOADED
    if _WISDOM_LOADED or not HAVE_PYFFTW:
        return
    _WISDOM_LOADED = True
    path = _cache_file()
    try:
        parts = decode_wisdom(path.read_bytes())
        if parts is not None:
            pyfftw.import_wisdom(parts)
    except (OSError, ValueError, TypeError):  # a damaged cache: plan afresh
        pass


def _save_cached_wisdom() -> None:
    if not HAVE_PYFFTW:
        return
    path = _cache_file()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        with open(tmp, "wb") as fh:
            fh.write(encode_wisdom(pyfftw.export_wisdom()))
        os.replace(tmp, path)
    except OSError:  # a read-only home is no reason to fail a run
        pass


def export_wisdom() -> bytes:
    """The FFTW wisdom of this process (:func:`encode_wisdom`; empty bytes without
    pyfftw)."""
    if not HAVE_PYFFTW:
        return b""
    return encode_wisdom(pyfftw.export_wisdom())


def import_wisdom(blob: bytes) -> bool:
    """Load FFTW wisdom saved by :func:`export_wisdom`; False (nothing loaded) for empty
    input, wisdom of another form (an older epmflow's pickle is never unpickled) or without
    pyfftw. :class:`ValueError` for malformed wisdom of this form."""
    parts = decode_wisdom(blob)
    if not HAVE_PYFFTW or parts is None:
        return False
    pyfftw.import_wisdom(parts)
    return True


_CGROUP_ROOT = Path("/sys/fs/cgroup")
_PROC_CGROUP = Path("/proc/self/cgroup")


def cgroup_cpu_limit() -> int | None:
    """The CPUs a Linux control group's quota allows this process (a container's ``docker
    --cpus``, a Kubernetes CPU limit), rounded up: ``ceil(quota / period)`` from cgroup v2's
    ``cpu.max`` of the process's group or cgroup v1's ``cpu.cfs_quota_us`` and
    ``cpu.cfs_period_us``; ``None`` where there is no quota (``max``, ``-1``) or no cgroup
    file to read. (Rounded up as ``dask.system.cpu_count`` rounds it; that reads v1 only in
    ``cpu,cpuacct/`` and ``cpuacct,cpu/``, not ``cpu/``, so a sweep's default worker count,
    :func:`epmflow.sweep.default_workers`, uses this instead.)"""
    try:  # cgroup v2: the process's own group (its line "0::/path"; v1 lines name others)
        group = next(line[3:] for line in _PROC_CGROUP.read_text().splitlines()
                     if line.startswith("0::"))
        quota, period = (_CGROUP_ROOT / group.lstrip("/") / "cpu.max").read_text().split()
        if quota == "max":
            return None
        return _ceil_cpus(int(quota), int(period))
    except (OSError, ValueError, StopIteration):
        pass
    for folder in ("cpu", "cpu,cpuacct", "cpuacct,cpu"):  # cgroup v1
        try:
            quota = int((_CGROUP_ROOT / folder / "cpu.cfs_quota_us").read_text())
            period = int((_CGROUP_ROOT / folder / "cpu.cfs_period_us").read_text())
        except (OSError, ValueError):
            continue
        return _ceil_cpus(quota, period)
    return None


def _ceil_cpus(quota: int, period: int) -> int | None:
    if quota <= 0 or period <= 0:  # (-1: no quota)
        return None
    return -(-quota // period)


def available_cores() -> int:
    """The cores this process may run on: its CPU affinity where the system tells it (what a
    batch system's allocation, ``taskset`` or ``numactl`` leave it; ``os.cpu_count()`` counts
    the whole node), else ``os.cpu_count()``; at most the CPUs of its control group's quota
    (:func:`cgroup_cpu_limit`: a container limited to one CPU of a two-core machine sees
    both cores in its affinity). (``os.process_cpu_count()`` from Python 3.13 reads the
    affinity, not the quota.)"""
    try:
        cores = max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    limit = cgroup_cpu_limit()
    return cores if limit is None else max(1, min(cores, limit))


def _auto_threads(n_points: int) -> int:
    # Measured on the 2-core development machine: a second thread pays from 64 x 64 on. The
    # cores are the process's (affinity, quota): on one allotted core a second thread buys nothing,
    # and loses where another process shares that core (docs/performance.md).
    return min(2, available_cores()) if n_points >= 64 * 64 else 1


class RealFFT:
    """Planned real-to-complex transforms over the trailing ``ndim`` axes of a stack.

    Parameters
    ----------
    shape
        Shape of the real buffer, e.g. ``(2, ny, nx)``.
    ndim
        2: rfft2 over axes (-2, -1) (periodic geometry); 1: rfft along x only (channel).
    backend
        ``"pyfftw"`` or ``"scipy"``; ``None`` picks :func:`default_backend`.
    threads
        Threads for the transforms; ``None`` chooses by size.

    Attributes
    ----------
    real : ndarray, shape ``shape``, float64
    spec : ndarray, shape ``shape[:-1] + (nx // 2 + 1,)``, complex128
    """

    def __init__(self, shape: tuple[int, ...], ndim: int = 2, backend: str | None = None,
                 threads: int | None = None):
        self.shape = tuple(int(s) for s in shape)
        self.axes = tuple(range(-ndim, 0))
        self.backend = backend or default_backend()
        if self.backend not in available_backends():
            raise ValueError(f"FFT backend {self.backend!r} is not available here; "
                             f"choose one of {available_backends()}")
        self.threads = int(threads) if threads else _auto_threads(int(np.prod(self.shape[-2:])))
        spec_shape = self.shape[:-1] + (self.shape[-1] // 2 + 1,)
        if self.backend == "pyfftw":
            self.real = pyfftw.empty_aligned(self.shape, dtype="float64")
            self.spec = pyfftw.empty_aligned(spec_shape, dtype="complex128")
            self.real[...] = 0.0
            with _LOCK:
                _load_cached_wisdom()
                before = pyfftw.export_wisdom()
                flags = ("FFTW_MEASURE",)
                self._fwd = pyfftw.FFTW(self.real, self.spec, axes=self.axes,
                                        direction="FFTW_FORWARD", flags=flags,
                                        threads=self.threads)
                self._bwd = pyfftw.FFTW(self.spec, self.real, axes=self.axes,
                                        direction="FFTW_BACKWARD",
                                        flags=flags + ("FFTW_DESTROY_INPUT",),
                                        threads=self.threads)
                if pyfftw.export_wisdom() != before:
                    _save_cached_wisdom()
            self.real[...] = 0.0
            self.spec[...] = 0.0
            # the plans' own calls, without the backend test of the methods (every step)
            self.forward = self._fwd.execute
            self.backward = self._bwd.execute
        else:
            self.real = np.zeros(self.shape)
            self.spec = np.zeros(spec_shape, dtype=complex)

    def forward(self) -> None:
        """``spec <- rfftn(real)`` over the transform axes."""
        if self.backend == "pyfftw":
            self._fwd.execute()
        else:
            import scipy.fft

            self.spec[...] = scipy.fft.rfftn(self.real, axes=self.axes)

    def backward(self) -> None:
        """``real <- N * irfftn(spec)`` (unnormalised; ``spec`` may be overwritten)."""
        if self.backend == "pyfftw":
            self._bwd.execute()
        else:
            import scipy.fft

            s = [self.shape[a] for a in self.axes]
            self.real[...] = scipy.fft.irfftn(self.spec, s=s, axes=self.axes, norm="forward")
