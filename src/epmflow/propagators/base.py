"""The interface every elastic propagator implements, and its shared numba kernels."""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["Propagator", "multiply_2x2_symmetric", "spectral_views"]


@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
def multiply_2x2_symmetric(a, b, g0, g1, g2):  # pragma: no cover - compiled
    """In place ``(a, b)_i <- [[g0, g1], [g1, g2]]_i @ (a, b)_i`` at every mode ``i``.

    ``a, b`` are the two components' complex spectra viewed as flat float64 arrays
    (re, im interleaved, length 2M); ``g0, g1, g2`` are the real multipliers (length M).
    Written on real and imaginary parts so that it vectorises (3x faster than complex).
    """
    for i in range(g0.size):
        x = g0[i]
        y = g1[i]
        z = g2[i]
        ar = a[2 * i]
        ai = a[2 * i + 1]
        br = b[2 * i]
        bi = b[2 * i + 1]
        a[2 * i] = x * ar + y * br
        a[2 * i + 1] = x * ai + y * bi
        b[2 * i] = y * ar + z * br
        b[2 * i + 1] = y * ai + z * bi


def spectral_views(spec: np.ndarray, mult: np.ndarray):
    """Flat views ``(a, b, g0, g1, g2)`` of a (2, ny, nk) complex spectrum and its
    (3, ny, nk) real multipliers, as :func:`multiply_2x2_symmetric` takes them."""
    a = spec[0].reshape(-1).view(np.float64)
    b = spec[1].reshape(-1).view(np.float64)
    return (a, b) + tuple(np.ascontiguousarray(mult[k]).reshape(-1) for k in range(3))


class Propagator:
    """Linear map from a plastic stress rate field to the elastic stress rate it induces.

    Every geometry holds a work array ``buffer`` of shape ``(2, ly, lx)`` (components
    ``xx, xy``): write the source into it, call :meth:`convolve`, read the response from it.
    The dynamics uses exactly this, so that a step allocates nothing. :meth:`apply` and
    :meth:`response` are the allocating conveniences for analysis and tests.
    """

    geometry: str = "abstract"
    buffer: np.ndarray

    def __init__(self, lx: int, ly: int, refine: int = 1, fft_backend: str | None = None,
                 fft_threads: int | None = None):
        if lx < 1 or ly < 1:
            raise ValueError("lattice sizes must be positive")
        self.lx = int(lx)
        self.ly = int(ly)
        self.refine = int(refine)

    @property
    def fft_backend(self) -> str:
        """The library of the planned transforms (``"none"``: a propagator without any)."""
        fft = getattr(self, "_fft", None)
        return "none" if fft is None else fft.backend

    @property
    def fft_threads(self) -> int:
        """The threads the transforms were planned with (the automatic choice resolved;
        0: a propagator without transforms). A :class:`~epmflow.simulation.Snapshot` keeps
        it, so that a restored run plans the same."""
        fft = getattr(self, "_fft", None)
        return 0 if fft is None else int(fft.threads)

    @property
    def shape(self) -> tuple[int, int]:
        """``(ly, lx)``."""
        return (self.ly, self.lx)

    def convolve(self) -> None:  # pragma: no cover - abstract
        """``buffer <- G * buffer`` in place."""
        raise NotImplementedError

    def apply(self, source: np.ndarray) -> np.ndarray:
        """Response to ``source`` (shape ``(2, ly, lx)``); returns a new array."""
        source = np.asarray(source, dtype=float)
        if source.shape != (2, self.ly, self.lx):
            raise ValueError(f"source must have shape (2, {self.ly}, {self.lx})")
        self.buffer[...] = source
        self.convolve()
        return self.buffer.copy()

    def response(self, component: str, row: int, col: int) -> np.ndarray:
        """Response ``(2, ly, lx)`` to a unit event of ``component`` ("xx" or "xy") at block
        ``(row, col)``: one column of the propagator."""
        if component not in ("xx", "xy"):
            raise ValueError("component must be 'xx' or 'xy'")
        src = np.zeros((2, self.ly, self.lx))
        src[0 if component == "xx" else 1, row, col] = 1.0
        return self.apply(src)
