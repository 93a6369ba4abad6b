"""The same bits from compiled and from cached kernels (docs/model.md, "Determinism and
restarts").

numba links a copy of every kernel a kernel calls into the caller's own compiled code (a
weak, ``linkonce_odr`` definition) and optimises it again there; with the fast-math flags of
the elementwise passes (``reassoc``: :data:`epmflow.dynamics.FAST_MATH`) LLVM may add a
reduction's vector lanes in another order in that copy than in the callee's own compiled
code (measured: ``_bound_pass``'s sums, ``steppers/thinned/segment.py``). Which copy a call
runs is decided when the code is loaded: the first definition of a symbol in the process
wins. A process that compiles its kernels compiles every callee on its own before its
callers, so every call runs the callee's own code; a process that loads the kernels from
numba's on-disk cache loaded only the kernels Python calls, so every call ran the copy
inside its caller: the last bits of a run depended on whether its kernels were compiled in
it (about 1e-16 relative in the running sum of ``sigma_xx``).

:func:`load_cached_kernels` makes a loading process resolve as a compiling one does: it
loads every small cached kernel of epmflow (:data:`PRELOAD_MAX_BYTES`) before the first is
called, smallest compiled code first (a callee's code is part of each of its callers', so it
is smaller than theirs).

The same function keeps the cache consistent with the sources. numba invalidates a cached
kernel when *its own* source file changes, not when a kernel it calls, in another file, does
(numba's caching notes; extending it was proposed upstream and not merged): the caller's cached
object code keeps the old callee linked in, and a load can run the old code, or round as it
did. :func:`load_cached_kernels` therefore hashes the sources of every module in
:data:`KERNEL_MODULES` and keeps the digest beside numba's cache (:data:`STAMP_NAME`); when it
differs (an edit, a checkout, an upgrade of a copy installed in place), it empties the index of
every epmflow kernel before any loads, so that every kernel compiles again from the current
sources, and writes the new digest. (Seen before this check: the channel's line
displacement differed in the last bit, 2e-16, between a cache filled across edits and a
fresh one, ``benchmarks/compare_versions.py``.)
"""

from __future__ import annotations

import hashlib
import importlib
import os
from pathlib import Path

__all__ = ["KERNEL_MODULES", "STAMP_NAME", "load_cached_kernels", "sources_digest"]

KERNEL_MODULES = (
    "epmflow.drive", "epmflow.dynamics", "epmflow.ledger", "epmflow.propagators.base",
    "epmflow.propagators.channel", "epmflow.hooks.channel", "epmflow.hooks.convection",
    "epmflow.steppers.jump", "epmflow.steppers.sparse", "epmflow.steppers.ensemble",
    "epmflow.steppers.thinned.segment", "epmflow.steppers.thinned.steps",
    "epmflow.threaded",
)
"""The modules that define numba kernels at module level (the ones other kernels call)."""

CALLBACKS = ("epmflow.threaded:_blocks_job",)
"""The Python functions of epmflow's cached C callbacks (``numba.cfunc``, built on first use,
so not module-level dispatchers): their cache is emptied with the kernels' when the sources
change. Their object code links the kernels they call as a dispatcher's does, and a stale one
rounded differently from the fresh update (seen: the team's sums of sigma_xx, 2e-16)."""

PRELOAD_MAX_BYTES = 128 * 1024
"""Cached object code above this size is not preloaded. The kernels whose copies matter are
the small callees with reductions (``_bound_pass``, ``project_field``, ...: a few KiB to a
few tens of KiB); the large ones (a stepper's whole loop, ``thinned_steps`` ~0.8 MiB) are
called from Python, load on their first call as before, and loading every one of them up
front cost a run with a full cache up to 3.7 s and 50 MiB."""

STAMP_NAME = "epmflow-kernel-sources.sha256"
"""The file, in the cache folder of :mod:`epmflow.dynamics`'s kernels, that holds the digest
of the kernel sources the cached kernels were compiled from."""

_loaded = False


def load_cached_kernels() -> int:
    """Load, once per process, every overload of epmflow's kernels that numba's on-disk
    cache holds for this machine and these sources, callees before callers.

    Call it before the first kernel runs (:class:`~epmflow.simulation.Simulation` does).
    Overloads not in the cache are left alone (they compile on first use, after the cached
    kernels they call were loaded here: as in a process that compiles everything). Returns
    the number of overloads loaded; 0 on a second call, or where numba's cache internals are
    not what this function expects (it never fails a run).
    """
    global _loaded
    if _loaded:
        return 0
    _loaded = True
    try:
        return _load_all()
    except Exception:  # pragma: no cover - another numba version: results as before
        return 0


def sources_digest() -> str:
    """SHA-256 of the sources of every module in :data:`KERNEL_MODULES`, in that order."""
    h = hashlib.sha256()
    for name in KERNEL_MODULES:
        module = importlib.import_module(name)
        h.update(name.encode() + b"\0" + Path(module.__file__).read_bytes() + b"\0")
    return h.hexdigest()


def _dispatchers() -> list:
    """Every cached kernel defined at module level in :data:`KERNEL_MODULES`."""
    from numba.core.registry import CPUDispatcher

    out = []
    for name in KERNEL_MODULES:
        module = importlib.import_module(name)
        for obj in vars(module).values():
            if (isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == name
                    and getattr(obj._cache, "_cache_file", None) is not None):
                out.append(obj)
    return out


def _callback_caches() -> list:
    """numba's on-disk caches of the :data:`CALLBACKS` (none is compiled to find them)."""
    from numba.core.caching import FunctionCache

    out = []
    for entry in CALLBACKS:
        name, attr = entry.split(":")
        out.append(FunctionCache(getattr(importlib.import_module(name), attr)))
    return out


def _check_sources(dispatchers: list) -> bool:
    """Empty every kernel's cache index if the kernel sources differ from those the cache was
    filled from (the module docstring); True if it did. A stamp that cannot be written (a
    read-only cache) leaves numba's own invalidation to apply alone."""
    home = [d for d in dispatchers if d.py_func.__module__ == "epmflow.dynamics"]
    if not home:
        return False
    stamp = Path(home[0]._cache.cache_path) / STAMP_NAME
    digest = sources_digest()
    try:
        if stamp.read_text().strip() == digest:
            return False
    except OSError:
        pass  # no stamp: a new cache, or one filled by a version before the check
    try:
        stamp.parent.mkdir(parents=True, exist_ok=True)
        for obj in dispatchers:
            obj._cache.flush()  # (an empty index: every overload compiles again)
        for cache in _callback_caches():
            cache.flush()
        tmp = stamp.with_name(f"{stamp.name}.{os.getpid()}.tmp")
        tmp.write_text(digest + "\n")
        os.replace(tmp, stamp)
    except OSError:
        return False
    return True


def _load_all() -> int:
    dispatchers = _dispatchers()
    if _check_sources(dispatchers):
        return 0  # (nothing cached is left to load)
    entries = []
    for obj in dispatchers:
        cache = obj._cache
        cache_file = cache._cache_file
        codegen = obj.targetctx.codegen()
        for key, data_name in cache_file._load_index().items():
            sig = key[0]
            if key != cache._index_key(sig, codegen) or sig in obj.overloads:
                continue  # another machine's, or stale; or already in memory
            try:
                size = os.path.getsize(cache_file._data_path(data_name))
            except OSError:
                continue
            if size > PRELOAD_MAX_BYTES:
                continue  # a large kernel (a stepper's loop) loads when first called
            entries.append((size, obj.py_func.__qualname__, obj, sig))
    entries.sort(key=lambda e: (e[0], e[1]))
    for _, _, obj, sig in entries:
        obj.compile(sig)  # (a cache hit: loads the object code)
    return len(entries)
