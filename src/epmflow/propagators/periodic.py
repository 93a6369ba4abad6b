r"""The periodic Eshelby propagator (paper: eq. formula_G_inf), with subblock refinement.

Conventions
-----------
Fields are stacks ``(2, ly, lx)`` of the two deviatoric components ``(xx, xy)``; axis -2 is y
(rows, index j, block centre y = j + 1/2), axis -1 is x. The propagator maps a plastic stress
rate ``s = n sigma / tau`` (equivalently a plastic strain, ``2 mu eps_pl``) to the elastic stress
rate it induces, ``G * s`` in eq. Master_eq. With ``p = 2 pi m / L_x``, ``q = 2 pi n / L_y``,
``k^2 = p^2 + q^2``, per wavevector

.. math::

    \hat G(p, q) = -v v^T, \qquad v = \left(\frac{p^2 - q^2}{k^2}, \frac{2 p q}{k^2}\right),

which is eq. formula_G_inf written as a projector: the response is the compatible part of the
eigenstrain minus the eigenstrain itself, so ``G = P - 1`` with ``P = w w^T`` the projection on
the strain ``w = (-2pq, p^2-q^2)/k^2`` of an incompressible displacement.

* ``k = 0`` (the mean) is set by the loading, never by the formula, which has no limit there:
  ``mean_mode="strain"`` (imposed strain, simple shear at fixed rate) gives ``G(0) = -1``: the
  mean stress relaxes by the mean plastic stress; ``mean_mode="stress"`` (imposed stress,
  creep) gives ``G(0) = 0``: the mean stress is kept.
* Nyquist lines (``m = L_x/2`` or ``n = L_y/2`` for even sizes): wavenumbers ``+pi`` and ``-pi``
  coincide; the off-diagonal entry is odd in ``p`` and in ``q``, so it is set to its average
  over the two, 0. The real-space kernel is then real, even under ``r -> -r`` and has the
  mirror symmetries of the continuum one (xx-xy odd under x -> -x and under y -> -y).
* ``p = 0`` and ``q != 0``: ``G_xy,xy = 0`` and ``G_xx,xy = 0``: a shear stress field uniform
  along x is not relaxed, which is mechanical equilibrium of each streamline.

Subblocks (paper: "Dynamics of the model and space discretisation"). With ``refine = r`` each
block is split into ``r x r`` subblocks, an event spreads uniformly over its ``r^2``
subblocks, and a block's response is the mean over its subblocks. That operator is still
translation invariant on the block lattice, so it is *exactly* a block-lattice multiplier:

.. math::

    \hat G_r(m, n) = \sum_{a,b=0}^{r-1} |B(p_{m + a L_x})|^2 |B(q_{n + b L_y})|^2
                     \hat G_{\rm fine}(m + a L_x, n + b L_y),
    \qquad |B(k)|^2 = \left(\frac{\sin(k/2)}{r \sin(k/(2r))}\right)^2,

the fine grid's wavenumbers being ``k = 2 pi (m + a L_x) / L_x`` folded into ``(-r pi, r pi]``.
The refinement therefore costs nothing per step: only the kernel is finer. Self-responses on
64 x 64 with ``G(0) = 0``: -0.570410 (xy), -0.429346 (xx) for r = 1 (the kernel's mean), and
-0.517864 (xy), -0.481892 (xx) for r = 2.
"""

from __future__ import annotations

import numpy as np

from .base import Propagator, multiply_2x2_symmetric, spectral_views
from .fft import RealFFT

__all__ = ["eshelby_multipliers", "refined_multipliers", "PeriodicPropagator"]


def _angular_wavenumbers(n: int, spacing: float = 1.0) -> np.ndarray:
    """``2 pi * fftfreq(n, spacing)``: wavenumbers of an n-point grid of the given spacing."""
    return 2.0 * np.pi * np.fft.fftfreq(n, d=spacing)


def eshelby_multipliers(ny: int, nx: int, spacing: float = 1.0) -> np.ndarray:
    """Eq. formula_G_inf on the full ``ny x nx`` FFT grid, with ``G(0) = 0``.

    Returns
    -------
    ndarray, shape (3, ny, nx)
        ``(G_xx,xx, G_xx,xy, G_xy,xy)``; ``G_xy,xx = G_xx,xy``. Nyquist off-diagonals are 0.
    """
    p = _angular_wavenumbers(nx, spacing)[None, :]
    q = _angular_wavenumbers(ny, spacing)[:, None]
    k2 = p**2 + q**2
    k2[0, 0] = 1.0  # the k = 0 entry is set below, never from the formula
    v1 = (p**2 - q**2) / k2
    v2 = 2.0 * p * q / k2
    g = np.stack([-v1 * v1, -v1 * v2, -v2 * v2])
    g[:, 0, 0] = 0.0
    if nx % 2 == 0:
        g[1, :, nx // 2] = 0.0
    if ny % 2 == 0:
        g[1, ny // 2, :] = 0.0
    return g


def refined_multipliers(ly: int, lx: int, refine: int = 1) -> np.ndarray:
    """Block-lattice multipliers of the ``refine x refine`` subblock scheme.

    Returns
    -------
    ndarray, shape (3, ly, lx)
        Full-grid multipliers ``(xx,xx; xx,xy; xy,xy)`` with ``G(0) = 0``; real and even in k.
    """
    r = int(refine)
    if r < 1:
        raise ValueError("refine must be >= 1")
    fine = eshelby_multipliers(r * ly, r * lx, spacing=1.0 / r)
    if r == 1:
        return fine
    kx = _angular_wavenumbers(r * lx, 1.0 / r)
    ky = _angular_wavenumbers(r * ly, 1.0 / r)

    def box2(k):
        # |B(k)|^2 of the mean over r subpoints at spacing 1/r
        h = k / (2.0 * r)
        out = np.ones_like(k)
        nz = np.abs(np.sin(h)) > 1e-300
        out[nz] = (np.sin(k[nz] / 2.0) / (r * np.sin(h[nz]))) ** 2
        return out

    w = box2(ky)[:, None] * box2(kx)[None, :]
    folded = (fine * w).reshape(3, r, ly, r, lx).sum(axis=(1, 3))
    if lx % 2 == 0:
        folded[1, :, lx // 2] = 0.0
    if ly % 2 == 0:
        folded[1, ly // 2, :] = 0.0
    folded[:, 0, 0] = 0.0
    return folded


class PeriodicPropagator(Propagator):
    """Bi-periodic lattice propagator, applied by rfft2.

    Parameters
    ----------
    lx, ly
        Lattice size in blocks.
    refine
        Subblocks per block edge (1: one point per block; 2: the paper's 2 x 2 scheme).
    mean_mode
        ``"strain"`` (imposed strain: ``G(0) = -1``) or ``"stress"`` (imposed stress: ``G(0) = 0``).
    fft_backend, fft_threads
        See :class:`epmflow.propagators.fft.RealFFT`.
    """

    geometry = "periodic"

    def __init__(self, lx: int, ly: int, refine: int = 1, mean_mode: str = "strain",
                 fft_backend: str | None = None, fft_threads: int | None = None):
        super().__init__(lx, ly, refine, fft_backend, fft_threads)
        if mean_mode not in ("strain", "stress"):
            raise ValueError("mean_mode must be 'strain' or 'stress'")
        self.mean_mode = mean_mode
        g = refined_multipliers(ly, lx, refine)
        if mean_mode == "strain":
            g[0, 0, 0] = -1.0
            g[2, 0, 0] = -1.0
        self.full_multipliers = g  # (3, ly, lx), G(0) included
        half = np.ascontiguousarray(g[:, :, : lx // 2 + 1])
        self._mult = half / float(lx * ly)  # the inverse transform is unnormalised
        self._fft = RealFFT((2, ly, lx), ndim=2, backend=fft_backend, threads=fft_threads)
        self.buffer = self._fft.real
        self._views = spectral_views(self._fft.spec, self._mult)
        self._multiply = self._bind_multiply  # compiled for the views on the first step

    def _bind_multiply(self, *views) -> None:
        # the overload for these views, called without numba's type dispatch (~2 us a step,
        # :func:`epmflow.dynamics.compiled`); bound on the first convolution, so that a run
        # that never convolves (the thinned path throughout) does not load it
        from ..dynamics import compiled

        self._multiply = compiled(multiply_2x2_symmetric, *views)
        self._multiply(*views)

    def convolve(self) -> None:
        """``buffer <- G * buffer`` in place."""
        self._fft.forward()
        self._multiply(*self._views)
        self._fft.backward()

    def kernel(self) -> np.ndarray:
        """Real-space block kernel, shape (2, 2, ly, lx): ``K[a, b, dy, dx]`` is component ``a``
        of the response at offset ``(dy, dx)`` (periodic) to a unit event of component ``b``."""
        k = np.fft.ifft2(self.full_multipliers).real
        return np.stack([np.stack([k[0], k[1]]), np.stack([k[1], k[2]])])
