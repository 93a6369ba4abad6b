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
"""

from __future__ import annotations

import importlib
import os

__all__ = ["KERNEL_MODULES", "load_cached_kernels"]

KERNEL_MODULES = (
    "epmflow.drive", "epmflow.dynamics", "epmflow.ledger", "epmflow.propagators.base",
    "epmflow.propagators.channel", "epmflow.hooks.channel", "epmflow.hooks.convection",
    "epmflow.steppers.jump", "epmflow.steppers.sparse", "epmflow.steppers.ensemble",
    "epmflow.steppers.thinned.segment", "epmflow.steppers.thinned.steps",
)
"""The modules that define numba kernels at module level (the ones other kernels call)."""

PRELOAD_MAX_BYTES = 128 * 1024
"""Cached object code above this size is not preloaded. The kernels whose copies matter are
the small callees with reductions (``_bound_pass``, ``project_field``, ...: a few KiB to a
few tens of KiB); the large ones (a stepper's whole loop, ``thinned_steps`` ~0.8 MiB) are
called from Python, load on their first call as before, and loading every one of them up
front cost a run with a full cache up to 3.7 s and 50 MiB."""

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


def _load_all() -> int:
    from numba.core.registry import CPUDispatcher

    entries = []
    for name in KERNEL_MODULES:
        module = importlib.import_module(name)
        for obj in vars(module).values():
            if not isinstance(obj, CPUDispatcher) or obj.py_func.__module__ != name:
                continue
            cache = obj._cache
            cache_file = getattr(cache, "_cache_file", None)
            if cache_file is None:
                continue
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
