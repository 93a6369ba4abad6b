r"""The wall-bounded (channel) propagator: x periodic, no-slip walls along x.

Paper: section "Implementation of parallel confining walls" and Appendix A; the construction
below is derived in ``docs/walls.md``, which also lists the misprints of the appendix.

Conventions
-----------
As in :mod:`epmflow.propagators.periodic`: fields are stacks ``(2, ly, lx)`` of the deviatoric
components ``(xx, xy)``; axis -2 is y (row j, block centre ``y = j + 1/2``), axis -1 is x
(periodic). The propagator maps a plastic strain (or a plastic stress rate ``2 mu eps_pl_dot``)
to the elastic strain (stress rate) it induces, with the same matrix (eqs. defG_inf, Master_eq).

Walls
-----
``walls="boundary"`` (the paper's main set-up): no-slip walls at ``y = 0`` and ``y = ly``, the
lattice edges. ``walls="centre"`` (the paper's wall-noise set-up): no-slip at ``y = 1/2`` and
``y = ly - 1/2``; rows 0 and ``ly - 1`` are wall rows whose centre lines are the walls. Only the
inner half of a wall block (between the wall and the medium) is deformable: its source acts
there, and its response is the mean over it (the outer half is the rigid wall). This needs an
even ``refine`` (the walls must lie on subblock boundaries); ``refine = 1`` is refused, because
there the wall rows' centres lie *on* the walls, where a shear eigenstrain is cancelled by its
image: wall-row shear sources would have no effect and wall-row shear responses would vanish,
which defeats the purpose of the set-up (see ``docs/walls.md``).

The operator (per streamwise Fourier mode)
------------------------------------------
The elastic response is ``G = P - 1``: ``P s`` is the total strain of the displacement that
minimises the elastic energy of the eigenstrain ``s`` over the admissible displacements
(incompressible, x-periodic, ``u = 0`` on the walls). With a stream function ``psi``
(``u_x = d_y psi``, ``u_y = -d_x psi``) expanded in the channel's sine series
``psi_n sin(q_n y) e^{i p x}``, ``q_n = pi n / L`` (``L`` the distance between the walls),
the strain of mode n is ``w_n = (i p q_n cos(q_n y), (p^2 - q_n^2) sin(q_n y) / 2)``; xx
fields are cosine series and xy fields sine series, i.e. DCT-II / DST-II of the rows (block
centres at half-integers). This is the paper's doubled system with the image event
``(s_xx, -s_xy)`` at ``(x, -y)``:

1. *Image part* (``u_y = 0`` on the walls): diagonal in ``(p, q_n)``; the 2 x 2 block acting on
   the (cosine, sine) coefficients is ``[[G_00, -i G_01], [i G_01, G_11]]`` with ``G`` the
   periodic multipliers of the doubled lattice (``lx x 2 ly``, eq. formula_G_inf) at
   ``(p, q_n)``; with ``refine`` the folded ones, :func:`refined_multipliers`.
2. *Wall forces* (``u_x = 0`` on the walls): two Lagrange multipliers per fine streamwise mode,
   the x-directed line forces of the paper. The constraints ``sum_n q_n psi_n = 0`` (lower
   wall) and ``sum_n (-1)^n q_n psi_n = 0`` (upper wall) split into even and odd n (the
   paper's E and O sets), and each removes one vector from the range of ``P``:
   ``G = G_image - sum_{E,O} b b^H / e``, ``b = sum_{n in set} (q_n / D_n) w_n``,
   ``e = sum_{n in set} q_n^2 / D_n``, with the stiffness ``D_n = (k_n^4 / 4) |sin_n|^2``
   (``|sin_n|^2`` the grid norm: ``N/2``, and ``N`` for the Nyquist mode ``n = N``). ``D_n``
   is the one that reproduces the doubled-lattice multipliers, so the operator is exactly
   symmetric (reciprocity) and its eigenvalues lie in ``[-1, 0]``.
3. *Streamwise mean* ``p = 0``: exact mechanical equilibrium. The x-averaged xy response is
   uniform, ``-(sum of s_xy over all blocks) / (lx ly)`` (block area 1; for centre walls the
   sum is area weighted and divided by the medium's area), and the x-averaged xx response is
   ``-s_xx`` row by row. The walls fix the macroscopic strain, so ``mean_mode`` is accepted for
   interface compatibility only and does not change the operator.

Wall kernels (``wall_kernel``; ``docs/walls.md`` section 12): ``"lattice"`` is item 2 as written,
the wall compliance ``e`` and the vectors ``b`` cut at the lattice's N sine modes (first-order
far-field error next to the walls). ``"continuum"`` (the default) takes ``e`` over all n and
``b`` as the subrow means of the continuum wall-force strain, both in closed form
(:func:`_continuum_wall_vectors`), then bounds the wall terms per coarse mode so that the
eigenvalues stay in ``[-1, 0]`` (:meth:`ChannelPropagator._bounded_wall_terms`): second order,
the same kernels and cost per step.

Subblocks (``refine = r``): every block is ``r x r`` subblocks; an event spreads over its
subblocks and a block's response is the mean over them. Along x this folds exactly into
block-lattice multipliers (aliases ``p' = p + 2 pi a`` weighted by ``B(p')^2``); along y it
folds into the coarse DCT for walls at block boundaries; for centre walls the image part runs
on the subrows. Each fine streamwise alias brings its two wall vectors, so a coarse mode has at
most ``2 r`` rank-1 wall terms, applied in ``O(ly)`` each.

Cost per :meth:`ChannelPropagator.convolve`: one rfft along x, one DCT-II/DST-II along y of
each component (a complex FFT of length N with Makhoul's reordering), a 2 x 2 multiply and
``2 r`` rank-1 updates per mode, and the inverses: ``O(lx ly log(lx ly))``, no allocation
(with the ``scipy`` fallback backend the transforms allocate).
"""

from __future__ import annotations

import numba
import numpy as np
import scipy.fft

from . import fft as _fftmod
from .base import Propagator
from .fft import RealFFT
from .periodic import eshelby_multipliers, refined_multipliers

try:  # pragma: no cover - import guard
    import pyfftw
except ImportError:  # pragma: no cover
    pyfftw = None

__all__ = ["ChannelPropagator", "WALLS", "WALL_KERNELS", "wall_grid", "sine_stiffness",
           "fine_x_aliases"]

WALLS = ("boundary", "centre")
WALL_KERNELS = ("continuum", "lattice")

JIT_OPTIONS = dict(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})


# -- geometry helpers (shared with epmflow.propagators.displacement) -------------------------

def wall_grid(ly: int, refine: int, walls: str):
    """The subrows of the medium between the walls.

    Returns
    -------
    n_fine : int
        Number ``N`` of subrows between the walls (spacing ``1/refine``).
    y_wall : float
        Position of the lower wall (block units; the upper one is ``y_wall + width``).
    width : float
        Distance ``L`` between the walls: ``ly`` (boundary) or ``ly - 1`` (centre).
    rows : ndarray, shape (N,), int
        Block row of each subrow.
    weight : ndarray, shape (ly,)
        Number of subrows of each block row inside the medium (``refine``, or
        ``refine / 2`` for the wall rows of centre walls).
    """
    r = int(refine)
    if walls == "boundary":
        n_fine = r * ly
        rows = np.repeat(np.arange(ly), r)
        return n_fine, 0.0, float(ly), rows, np.full(ly, float(r))
    if walls == "centre":
        if r % 2:
            raise ValueError(
                "walls='centre' needs an even refine (>= 2): the walls run through the wall "
                "rows' centres, which must lie on subblock boundaries; with refine=1 a wall "
                "row's shear source would be cancelled by its image")
        if ly < 3:
            raise ValueError("walls='centre' needs ly >= 3 (two wall rows and the medium)")
        h = r // 2
        n_fine = r * (ly - 1)
        rows = np.concatenate([np.zeros(h, int), np.repeat(np.arange(1, ly - 1), r),
                               np.full(h, ly - 1)])
        weight = np.full(ly, float(r))
        weight[0] = weight[-1] = h
        return n_fine, 0.5, float(ly - 1), rows, weight
    raise ValueError(f"walls must be one of {WALLS}, not {walls!r}")


def sine_stiffness(p, n_fine: int, width: float):
    """Wavenumbers ``q_n = pi n / L`` (n = 1..N) and stiffnesses ``D_n = (k_n^4/4) |sin_n|^2``.

    Parameters
    ----------
    p : array_like, shape (...)
        Streamwise wavenumbers.

    Returns
    -------
    q : ndarray, shape (N,)
    stiffness : ndarray, shape (..., N)
        The grid norm ``|sin_n|^2`` is ``N/2``, and ``N`` for the Nyquist mode ``n = N``.
    """
    q = np.pi * np.arange(1, n_fine + 1) / width
    norm = np.full(n_fine, n_fine / 2.0)
    norm[-1] = n_fine
    p = np.asarray(p, dtype=float)[..., None]
    return q, (p * p + q * q) ** 2 / 4.0 * norm


def _box2(k, r: int):
    """``|B(k)|^2`` of the mean over ``r`` subpoints at spacing ``1/r``."""
    k = np.asarray(k, dtype=float)
    if r == 1:
        return np.ones_like(k)
    h = k / (2.0 * r)
    out = np.ones_like(k)
    nz = np.abs(np.sin(h)) > 1e-300
    out[nz] = (np.sin(k[nz] / 2.0) / (r * np.sin(h[nz]))) ** 2
    return out


def fine_x_aliases(lx: int, refine: int):
    """Fine streamwise wavenumbers folding onto each coarse rfft mode.

    Returns
    -------
    p : ndarray, shape (lx // 2 + 1, refine)
        ``p'`` of the subcolumn grid (spacing ``1/refine``, folded into ``(-r pi, r pi]``)
        aliasing onto coarse mode m: fine indices ``m + a lx``.
    weight : ndarray, shape (lx // 2 + 1, refine)
        ``B(p')^2``, the weight of the subcolumn spreading and averaging (sums to 1 over a).
    """
    r = int(refine)
    nk = lx // 2 + 1
    kx = 2.0 * np.pi * np.fft.fftfreq(r * lx, d=1.0 / r)
    idx = np.arange(nk)[:, None] + lx * np.arange(r)[None, :]
    p = kx[idx]
    return p, _box2(p, r)


def _wall_vectors(p: np.ndarray, n_fine: int, width: float):
    """Strains ``b = (i u, v)`` of the even and odd wall-force modes on the subrows.

    Parameters
    ----------
    p : ndarray, shape (M,)
        Streamwise wavenumbers (non-zero).

    Returns
    -------
    u, v : ndarray, shape (2, M, N)
        ``[0]`` even set, ``[1]`` odd set: ``b_xx = i u``, ``b_xy = v`` at the subrow centres.
    e : ndarray, shape (2, M)
        ``sum_{n in set} q_n^2 / D_n``.
    """
    q, stiff = sine_stiffness(p, n_fine, width)
    n = np.arange(1, n_fine + 1)
    cu = p[:, None] * q * q / stiff  # amplitude of cos_n in u (n < N)
    cv = q * (p[:, None] ** 2 - q * q) / 2.0 / stiff  # amplitude of sin_n in v
    ee = q * q / stiff
    us, vs, es = [], [], []
    for parity in (0, 1):
        mask = (n % 2) == parity
        a = np.zeros((p.size, n_fine))  # DCT-III input: index n = 0..N-1, x_n = c_n / 2
        a[:, 1:] = np.where(mask[:-1], cu[:, :-1], 0.0) / 2.0
        us.append(scipy.fft.dct(a, type=3, axis=-1))
        b = np.where(mask, cv, 0.0)  # DST-III input: index n-1; Nyquist entry is not halved
        b[:, :-1] /= 2.0
        vs.append(scipy.fft.dst(b, type=3, axis=-1))
        es.append(np.where(mask, ee, 0.0).sum(axis=-1))
    return np.stack(us), np.stack(vs), np.stack(es)


def _line_force_series(theta, a):
    r"""Closed forms of the continuum wall-force series (all ``n >= 1``), ``a > 0``.

    ``F = sum n sin(n theta) / (n^2 + a^2)^2``, ``H = sum (a^2 - n^2) cos(n theta) /
    (n^2 + a^2)^2`` (valid for ``0 <= theta <= 2 pi``) and ``f = sum n^2 / (n^2 + a^2)^2``,
    from ``sum cos(n theta) / (n^2 + a^2) = pi cosh(a (pi - theta)) / (2 a sinh(pi a)) -
    1 / (2 a^2)`` (written with decaying exponentials: no overflow for large ``a``).

    Parameters
    ----------
    theta : ndarray, shape (K,)
    a : ndarray, shape (M,)

    Returns
    -------
    F, H : ndarray, shape (M, K)
    f : ndarray, shape (M,)
    """
    a = np.asarray(a, dtype=float)[:, None]
    theta = np.asarray(theta, dtype=float)[None, :]
    one_s = -np.expm1(-2.0 * np.pi * a)  # 1 - exp(-2 pi a)
    x1 = np.exp(-a * theta)
    x2 = np.exp(-a * (2.0 * np.pi - theta))
    ch = (x1 + x2) / one_s  # cosh(a (pi - theta)) / sinh(pi a)
    sh = (x1 - x2) / one_s  # sinh(a (pi - theta)) / sinh(pi a)
    coth = (2.0 - one_s) / one_s
    big_f = np.pi / (4.0 * a) * (np.pi * coth * sh - (np.pi - theta) * ch)
    big_h = np.pi / 2.0 * (np.pi * coth * ch - (np.pi - theta) * sh) - 0.5 / (a * a)
    csch2 = 4.0 * np.exp(-2.0 * np.pi * a) / (one_s * one_s)
    f = (np.pi * coth / a - np.pi ** 2 * csch2)[:, 0] / 4.0
    return big_f, big_h, f


def _continuum_wall_vectors(p: np.ndarray, n_fine: int, width: float):
    r"""Continuum counterpart of :func:`_wall_vectors`: all sine modes, subrow means.

    ``b = sum_{n in set} (q_n / D_n) w_n`` and ``e = sum_{n in set} q_n^2 / D_n`` summed over
    every ``n >= 1`` of the parity set with the continuum stiffness ``D_n = (k_n^4 / 4)
    (N / 2)``, and ``u, v`` the means of the wall-force strain over each subrow instead of
    its values at the centres. With ``a = p L / pi`` and ``theta = pi y / L``:
    ``u = (8 L a / pi^2) [F]``, ``v = (4 L / pi^2) [-H]`` (``[.]`` the difference across the
    subrow), ``e = 8 L^2 f / (pi^2 N)``; the even set is ``F(2 theta, a / 2) / 8``,
    ``H(2 theta, a / 2) / 4``, ``f(a / 2) / 4`` (:func:`_line_force_series`), the odd set the
    rest (paper, Appendix A: ``e_E(m) = e(m / 2) / 4``).

    Parameters
    ----------
    p : ndarray, shape (M,)
        Streamwise wavenumbers (non-zero).

    Returns
    -------
    u, v : ndarray, shape (2, M, N)
        ``[0]`` even set, ``[1]`` odd set: subrow means of ``b_xx = i u`` and ``b_xy = v``.
    e : ndarray, shape (2, M)
    """
    a = p * width / np.pi
    aa = np.abs(a)
    theta = np.pi * np.arange(n_fine + 1) / n_fine  # subrow edges
    f_all, h_all, e_all = _line_force_series(theta, aa)
    f_e, h_e, e_e = _line_force_series(2.0 * theta, aa / 2.0)
    f_e, h_e, e_e = f_e / 8.0, h_e / 4.0, e_e / 4.0
    us, vs, es = [], [], []
    for big_f, big_h, f in ((f_e, h_e, e_e), (f_all - f_e, h_all - h_e, e_all - e_e)):
        us.append(8.0 * width / np.pi ** 2 * a[:, None] * np.diff(big_f, axis=-1))
        vs.append(-4.0 * width / np.pi ** 2 * np.diff(big_h, axis=-1))
        es.append(8.0 * width ** 2 / (np.pi ** 2 * n_fine) * f)
    return np.stack(us), np.stack(vs), np.stack(es)


# -- compiled kernels ---------------------------------------------------------------------------
# The y transforms are DCT-II (xx) and DST-II (xy) of the complex x-spectra, done by one complex
# FFT of length N per component (Makhoul's reordering; FFTW's r2r DCT is ~4x slower than its c2c
# here): ``Z_k = w_k V_k + conj(w_k) V_{N-k}``, ``w_k = exp(-i pi k / (2N))``, and
# ``DST-II[x]_{N-1-k} = DCT-II[(-1)^j x_j]_k``. The reordering, the sign flip, the subrow
# spreading and the wall-term dot products share one pass (``_gather``); the twiddles and the
# 2 x 2 image multipliers another (``_image_spectral``); the inverse reordering, the subrow means
# and the rank-1 wall terms a third (``_scatter``).

@numba.njit(**JIT_OPTIONS)
def _gather(spec, ybuf, start, count, pos, ru, rv, d, scratch):  # pragma: no cover - compiled
    """Wall-term dots ``d[t, m] = <R_t(m), F(m)>`` (``R = (i u, v)``) and the reordered,
    spread rows ``ybuf[c, pos[k]] = (+-1) spec[c, row(k)]`` (sign ``(-1)^k`` for xy).

    Float views (re, im interleaved): ``spec`` (2, ly, 2 nk), ``ybuf`` (2, N, 2 nk),
    ``d`` (T, 2 nk), ``scratch`` (4, 2 nk). ``ru, rv`` (ceil(ly/2), T, 2 nk): the wall
    vectors on the lower half of the rows, each value twice (for the real and the imaginary
    part: the loops then vectorise); the upper half follows from the mirror y -> L - y,
    under which u is even and v odd for the even terms (t even), and the reverse for odd t.
    With ``G = -i F_xx``, ``conj(i u) F_xx = u G``. Block row j covers the subrows
    ``start[j] .. start[j] + count[j] - 1``.
    """
    n_half, n_terms, n2 = ru.shape
    ly = spec.shape[1]
    d[:, :] = 0.0
    for j in range(n_half):
        jj = ly - 1 - j
        if jj > j:
            for i in range(0, n2, 2):
                scratch[0, i] = spec[0, j, i + 1] + spec[0, jj, i + 1]
                scratch[0, i + 1] = -spec[0, j, i] - spec[0, jj, i]
                scratch[1, i] = spec[0, j, i + 1] - spec[0, jj, i + 1]
                scratch[1, i + 1] = spec[0, jj, i] - spec[0, j, i]
            for i in range(n2):
                scratch[2, i] = spec[1, j, i] + spec[1, jj, i]
                scratch[3, i] = spec[1, j, i] - spec[1, jj, i]
        else:  # the middle row of an odd lattice
            for i in range(0, n2, 2):
                scratch[0, i] = spec[0, j, i + 1]
                scratch[0, i + 1] = -spec[0, j, i]
                scratch[1, i] = spec[0, j, i + 1]
                scratch[1, i + 1] = -spec[0, j, i]
            for i in range(n2):
                scratch[2, i] = spec[1, j, i]
                scratch[3, i] = spec[1, j, i]
        for t in range(n_terms):
            a = 1 if t % 2 else 0  # xx: u even (sum) for even t, odd (difference) for odd t
            b = 2 if t % 2 else 3  # xy: the reverse
            for i in range(n2):
                d[t, i] += ru[j, t, i] * scratch[a, i] + rv[j, t, i] * scratch[b, i]
        for w in range(1 if jj == j else 2):  # the rows are in cache: reorder them into ybuf
            row = jj if w else j
            for k in range(start[row], start[row] + count[row]):
                p = pos[k]
                sg = 1.0 - 2.0 * (k % 2)
                for i in range(n2):
                    ybuf[0, p, i] = spec[0, row, i]
                    ybuf[1, p, i] = sg * spec[1, row, i]


@numba.njit(inline="always", **JIT_OPTIONS)
def _untwiddle(ybuf, comp, k, kk, r0, i0, c, s):  # pragma: no cover - compiled
    """Coefficients k and N - k (re, im, re, im) from the FFT bins k, N - k of one component
    (``P = a_k + a_{N-k}``, ``M = a_k - a_{N-k}``, twiddle ``w_k = c - i s``)."""
    pr = ybuf[comp, k, r0] + ybuf[comp, kk, r0]
    pi = ybuf[comp, k, i0] + ybuf[comp, kk, i0]
    mr = ybuf[comp, k, r0] - ybuf[comp, kk, r0]
    mi = ybuf[comp, k, i0] - ybuf[comp, kk, i0]
    return c * pr + s * mi, c * pi - s * mr, s * pr - c * mi, s * pi + c * mr


@numba.njit(inline="always", **JIT_OPTIONS)
def _image_multiply(g0, g1, g2, xr, xi, yr, yi):  # pragma: no cover - compiled
    """``X' = g0 X - i g1 Y``, ``Y' = i g1 X + g2 Y`` on real and imaginary parts."""
    return g0 * xr + g1 * yi, g0 * xi - g1 * yr, g2 * yr - g1 * xi, g2 * yi + g1 * xr


@numba.njit(inline="always", **JIT_OPTIONS)
def _retwiddle(ybuf, comp, k, kk, r0, i0, c, s, zr, zi, wr, wi):  # pragma: no cover
    """Bins k, N - k of one component from coefficients ``Z_k = z``, ``Z_{N-k} = w``:
    ``V_k = conj(w_k)(Z_k - i Z_{N-k}) / 2``, ``V_{N-k} = w_k (Z_k + i Z_{N-k}) / 2``."""
    ar = 0.5 * (zr + wi)
    ai = 0.5 * (zi - wr)
    br = 0.5 * (zr - wi)
    bi = 0.5 * (zi + wr)
    ybuf[comp, k, r0] = c * ar - s * ai
    ybuf[comp, k, i0] = c * ai + s * ar
    ybuf[comp, kk, r0] = c * br + s * bi
    ybuf[comp, kk, i0] = c * bi - s * br


@numba.njit(**JIT_OPTIONS)
def _image_spectral(ybuf, wre, wim, gxx, gc, gxy):  # pragma: no cover - compiled
    """Twiddles to DCT-II / DST-II coefficients, the 2 x 2 image multipliers, twiddles back.

    ``ybuf`` (2, N, 2 nk), float view of the FFTs of the reordered rows; ``w_k = wre - i wim``
    (N,); ``gxx, gc, gxy`` (N + 1, nk) real at mode n = 0..N:
    ``X' = gxx X - i gc Y``, ``Y' = i gc X + gxy Y`` (X cosine, Y sine coefficients).
    Written on real and imaginary parts so that it vectorises."""
    n = ybuf.shape[1]
    nk = ybuf.shape[2] // 2
    for m in range(nk):  # k = 0: X_0 = 2 V_0 (n = 0) and Y_N = 2 V'_0 (n = N)
        g = gxx[0, m]
        ybuf[0, 0, 2 * m] *= g
        ybuf[0, 0, 2 * m + 1] *= g
        g = gxy[n, m]
        ybuf[1, 0, 2 * m] *= g
        ybuf[1, 0, 2 * m + 1] *= g
    for k in range(1, (n + 1) // 2):
        kk = n - k
        c = wre[k]
        s = wim[k]
        for m in range(nk):
            r0 = 2 * m
            i0 = r0 + 1
            # X_k, X_{N-k} from the xx FFT
            xkr, xki, xkkr, xkki = _untwiddle(ybuf, 0, k, kk, r0, i0, c, s)
            # Yhat_k, Yhat_{N-k} from the sign-flipped xy FFT; Y_k = Yhat_{N-k}
            ykkr, ykki, ykr, yki = _untwiddle(ybuf, 1, k, kk, r0, i0, c, s)
            # multipliers at n = k and n = N - k
            axr, axi, ayr, ayi = _image_multiply(gxx[k, m], gc[k, m], gxy[k, m],
                                                 xkr, xki, ykr, yki)
            bxr, bxi, byr, byi = _image_multiply(gxx[kk, m], gc[kk, m], gxy[kk, m],
                                                 xkkr, xkki, ykkr, ykki)
            # back: xx with Z_k = X'_k, Z_{N-k} = X'_{N-k}; xy with Z_k = Y'_{N-k}, ...
            _retwiddle(ybuf, 0, k, kk, r0, i0, c, s, axr, axi, bxr, bxi)
            _retwiddle(ybuf, 1, k, kk, r0, i0, c, s, byr, byi, ayr, ayi)
    if n % 2 == 0 and n > 1:  # k = N/2 pairs with itself: Z = sqrt(2) V
        k = n // 2
        for m in range(nk):
            xr = ybuf[0, k, 2 * m]
            xi = ybuf[0, k, 2 * m + 1]
            yr = ybuf[1, k, 2 * m]
            yi = ybuf[1, k, 2 * m + 1]
            (ybuf[0, k, 2 * m], ybuf[0, k, 2 * m + 1], ybuf[1, k, 2 * m],
             ybuf[1, k, 2 * m + 1]) = _image_multiply(gxx[k, m], gc[k, m], gxy[k, m], xr, xi,
                                                      yr, yi)


@numba.njit(**JIT_OPTIONS)
def _scatter(ybuf, spec, start, count, pos, ru, rv, d, row_factor, real_last,
             scratch):  # pragma: no cover - compiled
    """Subrow means of the inverse-reordered rows into ``spec``, minus the wall terms
    ``c_j sum_t R_t(m) d[t, m]`` (arrays as in :func:`_gather`; ``row_factor`` (ly,) is
    mirror symmetric; ``scratch`` (T, 2 nk) receives ``i d``). The m = 0 bin, and the
    Nyquist bin if ``real_last``, are made real (the real transform drops their imaginary
    parts anyway)."""
    n_half, n_terms, n2 = ru.shape
    ly = spec.shape[1]
    for t in range(n_terms):
        for i in range(0, n2, 2):
            scratch[t, i] = -d[t, i + 1]
            scratch[t, i + 1] = d[t, i]
    for j in range(n_half):
        jj = ly - 1 - j
        for w in range(1 if jj == j else 2):
            row = jj if w else j
            inv = 1.0 / count[row]
            k0 = start[row]
            p = pos[k0]
            sg = (1.0 - 2.0 * (k0 % 2)) * inv
            for i in range(n2):
                spec[0, row, i] = inv * ybuf[0, p, i]
                spec[1, row, i] = sg * ybuf[1, p, i]
            for k in range(k0 + 1, k0 + count[row]):
                p = pos[k]
                sg = (1.0 - 2.0 * (k % 2)) * inv
                for i in range(n2):
                    spec[0, row, i] += inv * ybuf[0, p, i]
                    spec[1, row, i] += sg * ybuf[1, p, i]
        c = row_factor[j]
        for t in range(n_terms):
            for i in range(n2):
                spec[0, j, i] -= c * ru[j, t, i] * scratch[t, i]
                spec[1, j, i] -= c * rv[j, t, i] * d[t, i]
        if jj == j:
            continue
        for t in range(n_terms):
            su = -c if t % 2 else c  # mirror signs of u and v on row jj
            sv = c if t % 2 else -c
            for i in range(n2):
                spec[0, jj, i] -= su * ru[j, t, i] * scratch[t, i]
                spec[1, jj, i] -= sv * rv[j, t, i] * d[t, i]
    for j in range(ly):
        spec[0, j, 1] = 0.0
        spec[1, j, 1] = 0.0
        if real_last:
            spec[0, j, n2 - 1] = 0.0
            spec[1, j, n2 - 1] = 0.0


# -- the propagator -----------------------------------------------------------------------------

class _ColumnFFT:
    """In-place complex FFT along axis 1 of a (2, N, nk) array (unnormalised both ways).

    Planned like :class:`~epmflow.propagators.fft.RealFFT` (``FFTW_MEASURE``, with the same
    wisdom handling, so that a restored run reuses the same plans and rounds identically)."""

    def __init__(self, buf: np.ndarray, backend: str, threads: int):
        self.buf = buf
        self.backend = backend
        self.threads = threads
        if backend == "pyfftw":
            saved = buf.copy()
            kw = dict(axes=(1,), flags=("FFTW_MEASURE", "FFTW_DESTROY_INPUT"), threads=threads)
            with _fftmod._LOCK:
                _fftmod._load_cached_wisdom()
                before = pyfftw.export_wisdom()
                self._fwd = pyfftw.FFTW(buf, buf, direction="FFTW_FORWARD", **kw)
                self._bwd = pyfftw.FFTW(buf, buf, direction="FFTW_BACKWARD", **kw)
                if pyfftw.export_wisdom() != before:
                    _fftmod._save_cached_wisdom()
            buf[...] = saved

    def forward(self) -> None:
        if self.backend == "pyfftw":
            self._fwd.execute()
        else:
            self.buf[...] = scipy.fft.fft(self.buf, axis=1, workers=self.threads)

    def backward(self) -> None:
        if self.backend == "pyfftw":
            self._bwd.execute()
        else:
            self.buf[...] = scipy.fft.ifft(self.buf, axis=1, norm="forward",
                                           workers=self.threads)


class ChannelPropagator(Propagator):
    """Channel propagator: x periodic, no-slip walls (paper: "Implementation of parallel
    confining walls", Appendix A).

    Parameters
    ----------
    lx, ly
        Lattice size in blocks (``ly`` rows between, or including, the walls).
    refine
        Subblocks per block edge (1: one point per block; 2: the paper's 2 x 2 scheme).
    mean_mode
        ``"strain"`` or ``"stress"``, accepted for interface compatibility: the fixed walls fix
        the macroscopic strain, so the mean shear response is always ``-<s_xy>`` (the operator
        does not depend on it).
    walls
        ``"boundary"``: no slip at ``y = 0`` and ``y = ly``; ``"centre"``: at ``y = 1/2`` and
        ``y = ly - 1/2`` (rows 0 and ``ly - 1`` are wall rows; needs an even ``refine``; the
        y transforms then have length ``refine (ly - 1)``, fastest for ``ly = 2^k + 1``).
    wall_kernel
        ``"continuum"`` (default) or ``"lattice"``: the wall terms (module docstring).
    fft_backend, fft_threads
        See :class:`epmflow.propagators.fft.RealFFT`.

    Attributes
    ----------
    buffer : ndarray, shape (2, ly, lx)
        Work array: write the source, call :meth:`convolve`, read the response.
    wall_positions : tuple of float
        ``y`` of the two no-slip lines.
    row_area : ndarray, shape (ly,)
        Area of each block inside the medium (1, or 1/2 for wall rows of centre walls). The
        operator is symmetric in the inner product weighted by it (reciprocity
        ``area_A G_ab(A <- B) = area_B G_ba(B <- A)``).
    """

    geometry = "channel"

    def __init__(self, lx: int, ly: int, refine: int = 1, mean_mode: str = "strain",
                 walls: str = "boundary", wall_kernel: str = "continuum",
                 fft_backend: str | None = None, fft_threads: int | None = None):
        super().__init__(lx, ly, refine, fft_backend, fft_threads)
        if wall_kernel not in WALL_KERNELS:
            raise ValueError(f"wall_kernel must be one of {WALL_KERNELS}, not {wall_kernel!r}")
        self.wall_kernel = wall_kernel
        if mean_mode not in ("strain", "stress"):
            raise ValueError("mean_mode must be 'strain' or 'stress'")
        if self.refine < 1:
            raise ValueError("refine must be >= 1")
        self.mean_mode = mean_mode
        self.walls = walls
        r = self.refine
        n_fine, y0, width, rows, weight = wall_grid(self.ly, r, walls)
        self.n_fine = n_fine
        self.width = width
        self.wall_positions = (y0, y0 + width)
        self.fine_rows = rows
        self.row_area = weight / r
        self._weight = weight
        lx, ly = self.lx, self.ly
        nk = lx // 2 + 1
        self._fft = RealFFT((2, ly, lx), ndim=1, backend=fft_backend, threads=fft_threads)
        self.buffer = self._fft.real
        backend = self._fft.backend
        # the image part runs on the block rows (boundary walls: the subrows fold into the
        # doubled lattice's multipliers) or on the subrows (centre walls)
        self._folded = walls == "boundary"
        n_img = ly if self._folded else n_fine
        rows_img = np.arange(ly) if self._folded else rows
        if backend == "pyfftw":
            self._ybuf = pyfftw.empty_aligned((2, n_img, nk), dtype="complex128")
        else:
            self._ybuf = np.empty((2, n_img, nk), dtype=complex)
        self._ybuf[...] = 0.0
        self._yfft = _ColumnFFT(self._ybuf, backend, self._fft.threads)
        k = np.arange(n_img)
        self._pos = np.where(k % 2 == 0, k // 2, n_img - 1 - (k - 1) // 2).astype(np.int64)
        self._start = np.searchsorted(rows_img, np.arange(ly)).astype(np.int64)
        self._count = np.bincount(rows_img, minlength=ly).astype(np.int64)
        theta = np.pi * k / (2.0 * n_img)
        self._wre = np.cos(theta)
        self._wim = np.sin(theta)
        self._image = self._image_multipliers(n_img)
        ru, rv = self._wall_terms()
        half = (ly + 1) // 2  # the mirror y -> L - y gives the upper rows
        # (half, T, 2 nk): rows of the lower half, each value twice (re, im)
        self._ru = np.repeat(ru[:, :half].transpose(1, 0, 2), 2, axis=2)
        self._rv = np.repeat(rv[:, :half].transpose(1, 0, 2), 2, axis=2)
        self._d = np.zeros((ru.shape[0], 2 * nk))
        self._scratch = np.zeros((max(4, ru.shape[0]), 2 * nk))
        self._row_factor = 1.0 / (lx * weight)
        self._spec_f = self._fft.spec.view(np.float64)
        self._ybuf_f = self._ybuf.view(np.float64)

    # -- construction ----------------------------------------------------------------------
    def _image_multipliers(self, n_img: int):
        """``(gxx, gc, gxy)``, each ``(n_img + 1, nk)`` at y modes ``n = 0..n_img``,
        normalised for the unnormalised transforms."""
        lx, ly, r = self.lx, self.ly, self.refine
        nk = lx // 2 + 1
        if self._folded:
            g = refined_multipliers(2 * ly, lx, r)[:, :, :nk]
        else:
            n = self.n_fine
            fine = eshelby_multipliers(2 * n, r * lx, spacing=1.0 / r)
            kx = 2.0 * np.pi * np.fft.fftfreq(r * lx, d=1.0 / r)
            g = (fine * _box2(kx, r)).reshape(3, 2 * n, r, lx).sum(axis=2)[:, :, :nk]
            if lx % 2 == 0:
                g[1, :, lx // 2] = 0.0
        gxx = np.zeros((n_img + 1, nk))
        gc = np.zeros((n_img + 1, nk))
        gxy = np.zeros((n_img + 1, nk))
        gxx[:n_img] = g[0, :n_img]
        gc[1:n_img] = g[1, 1:n_img]
        gxy[1:] = g[2, 1:n_img + 1]
        # p = 0: exact equilibrium, xx fully relaxed, xy left to the wall term
        gxx[:n_img, 0] = -1.0
        gc[:, 0] = 0.0
        gxy[:, 0] = 0.0
        scale = 1.0 / (n_img * lx)  # the transforms are unnormalised (factor N lx)
        return tuple(np.ascontiguousarray(a * scale) for a in (gxx, gc, gxy))

    def _wall_terms(self):
        """Right vectors of the rank-1 wall terms, ``(u, v)`` of ``R = (i u, v)``, (T, ly, nk)
        each: ``G_wall = -diag(1 / weight) sum_t R_t R_t^H`` per coarse mode (term
        ``t = 2 a + parity`` of fine alias a; ``t = 1`` of m = 0 the uniform shear term)."""
        lx, ly, r = self.lx, self.ly, self.refine
        nk = lx // 2 + 1
        n, rows = self.n_fine, self.fine_rows
        p, w = fine_x_aliases(lx, r)
        ru = np.zeros((2 * r, ly, nk))
        rv = np.zeros((2 * r, ly, nk))
        # p = 0 (m = 0, alias 0): the uniform shear term, gamma = 1/N, v = subrow counts
        ru_m0 = np.zeros(ly)
        rv_m0 = self._weight / np.sqrt(n)
        sel = (np.arange(nk)[:, None] > 0) & (w > 1e-300)
        idx = np.nonzero(sel)
        if idx[0].size:
            vectors = _wall_vectors if self.wall_kernel == "lattice" else _continuum_wall_vectors
            u, v, e = vectors(p[idx], n, self.width)
            # sum the subrows of each block row (contiguous): (2, K, N) -> (2, K, ly)
            starts = np.searchsorted(rows, np.arange(ly))
            u_c = np.add.reduceat(u, starts, axis=-1)
            v_c = np.add.reduceat(v, starts, axis=-1)
            if self.wall_kernel == "lattice":
                # (2, K); a set without modes (N = 1 has no even n) constrains nothing
                s = np.sqrt(w[idx] / np.where(e > 0, e, np.inf))
                for parity in (0, 1):
                    t = 2 * idx[1] + parity
                    ru[t, :, idx[0]] = u_c[parity] * s[parity][:, None]
                    rv[t, :, idx[0]] = v_c[parity] * s[parity][:, None]
            else:
                bu = np.zeros((2, nk, r, ly))
                bv = np.zeros((2, nk, r, ly))
                ee = np.ones((2, nk, r))
                s = np.sqrt(w[idx])[:, None]
                bu[:, idx[0], idx[1]] = u_c * s
                bv[:, idx[0], idx[1]] = v_c * s
                ee[:, idx[0], idx[1]] = e
                bu, bv = self._bounded_wall_terms(bu, bv, ee)
                for parity in (0, 1):
                    ru[parity::2] = bu[parity].transpose(1, 2, 0)
                    rv[parity::2] = bv[parity].transpose(1, 2, 0)
                ru[:, :, 0] = 0.0
                rv[:, :, 0] = 0.0
        ru[1, :, 0] = ru_m0  # the odd slot: v even under the mirror
        rv[1, :, 0] = rv_m0
        if ly % 2:  # the mirror-odd part vanishes on the middle row
            ru[1::2, ly // 2] = 0.0
            rv[0::2, ly // 2] = 0.0
        return np.ascontiguousarray(ru), np.ascontiguousarray(rv)

    def _bounded_wall_terms(self, bu, bv, e):
        r"""Wall terms ``B E^{-1} B^H`` of the continuum kernel, kept inside ``[-1, 0]``.

        Per coarse mode and parity set, with ``Q = 1 + G_image`` on the block space (real
        symmetric after ``xx -> -i xx`` and the row weights ``W^{1/2}``; positive
        semidefinite), ``Q - B E^{-1} B^T >= 0`` iff B lies in range(Q) and ``E >= B^T Q^+ B``.
        B is projected onto range(Q) (it matters where Q is singular: refine 1) and
        ``E = E_c^{1/2} V diag(max(w, 1)) V^T E_c^{1/2}`` with ``E_c = diag(e)`` and
        ``E_c^{-1/2} (B^T Q^+ B) E_c^{-1/2} = V diag(w) V^T``: the continuum weights wherever
        they already keep the spectrum (``w <= 1``), the least increase otherwise. Returned
        as ``B E_c^{-1/2} V diag(max(w, 1))^{-1/2}`` (unit weights, same parity set, so the
        mirror symmetry of the vectors is kept).

        Parameters
        ----------
        bu, bv : ndarray, shape (2, nk, r, ly)
            ``sqrt(B(p')^2)`` times the block sums of ``u, v`` per parity, mode, alias.
        e : ndarray, shape (2, nk, r)
            Continuum ``e`` (1 where the alias carries no weight).

        Returns
        -------
        bu, bv : ndarray, shape (2, nk, r, ly)
        """
        root = np.sqrt(self._weight)
        b = np.concatenate([bu, bv], axis=-1) / np.tile(root, 2)  # (2, nk, r, 2 ly)
        qb, b = self._image_pinv(b)
        gram = np.einsum("smai,smbi->smab", b, qb)
        sc = 1.0 / np.sqrt(e)
        gram = gram * sc[..., :, None] * sc[..., None, :]
        lam, vec = np.linalg.eigh(0.5 * (gram + np.swapaxes(gram, -1, -2)))
        fac = vec / np.sqrt(np.maximum(lam, 1.0))[..., None, :]  # (2, nk, r, r)
        out = np.einsum("smai,sma,smab->smbi", b, sc, fac) * np.tile(root, 2)
        ly = self.ly
        return out[..., :ly], out[..., ly:]

    def _image_pinv(self, b):
        """``Q^+ b`` and the projection of ``b`` onto range(Q), ``Q = 1 + G_image`` per coarse
        mode in the symmetric real form of :meth:`_bounded_wall_terms`; ``b`` (..., nk, r,
        2 ly). Boundary walls: Q is 2 x 2 block diagonal in the orthonormal DCT-II / DST-II
        basis of the block rows; centre walls: conjugate gradients on the subrows."""
        lx, ly = self.lx, self.ly
        nk = lx // 2 + 1
        n_img = self._ybuf.shape[1]
        gxx, gc, gxy = (g * (n_img * lx) for g in self._image)  # (n_img + 1, nk)
        tol = 1e-10
        if self._folded:
            bx = scipy.fft.dct(b[..., :ly], type=2, norm="ortho", axis=-1)
            by = scipy.fft.dst(b[..., ly:], type=2, norm="ortho", axis=-1)
            z = np.zeros(b.shape[:-1] + (ly + 1, 2))  # mode n = 0..ly: (cos, sin) coefficients
            z[..., :ly, 0] = bx
            z[..., 1:, 1] = by
            q = np.zeros((nk, ly + 1, 2, 2))
            q[..., 0, 0] = 1.0 + gxx.T
            q[..., 1, 1] = 1.0 + gxy.T
            q[..., 0, 1] = q[..., 1, 0] = -gc.T
            q[:, 0, 1, 1] = 1.0  # no sine at n = 0, no cosine at n = ly
            q[:, ly, 0, 0] = 1.0
            lam, vec = np.linalg.eigh(q)  # (nk, ly + 1, 2), (nk, ly + 1, 2, 2)
            keep = lam > tol
            inv = np.where(keep, 1.0 / np.where(keep, lam, 1.0), 0.0)
            pinv = np.einsum("mnik,mnk,mnjk->mnij", vec, inv, vec)
            proj = np.einsum("mnik,mnk,mnjk->mnij", vec, keep.astype(float), vec)
            zq = np.einsum("mnij,...manj->...mani", pinv, z)
            zp = np.einsum("mnij,...manj->...mani", proj, z)

            def back(zz):
                return np.concatenate([
                    scipy.fft.idct(zz[..., :ly, 0], type=2, norm="ortho", axis=-1),
                    scipy.fft.idst(zz[..., 1:, 1], type=2, norm="ortho", axis=-1)], axis=-1)
            return back(zq), back(zp)
        # centre walls: Q = A^T (1 + G_fine) A with A the orthonormal spreading onto the
        # subrows. Q^+ b by conjugate gradients (all modes and vectors at once, Q applied with
        # the subrow transforms); Q has a null vector, orthogonal to the wall vectors (checked:
        # their projection onto range(Q) moves them by < 2e-15), so b is returned as it is
        n, rows = self.n_fine, self.fine_rows
        spread = 1.0 / np.sqrt(self._weight[rows])
        gxx, gc, gxy = (np.ascontiguousarray(g.T) for g in (gxx, gc, gxy))  # (nk, n + 1)
        active = np.arange(nk) > 0  # m = 0 carries no wall vectors here

        def q_apply(x):
            fx = scipy.fft.dct(x[..., :ly][..., rows] * spread, type=2, norm="ortho", axis=-1)
            fy = scipy.fft.dst(x[..., ly:][..., rows] * spread, type=2, norm="ortho", axis=-1)
            gx = (1.0 + gxx[:, None, :n]) * fx
            gx[..., 1:] -= gc[:, None, 1:n] * fy[..., :-1]
            gy = (1.0 + gxy[:, None, 1:]) * fy
            gy[..., :-1] -= gc[:, None, 1:n] * fx[..., 1:]
            out = np.empty_like(x)
            starts = np.searchsorted(rows, np.arange(ly))
            out[..., :ly] = np.add.reduceat(
                scipy.fft.idct(gx, type=2, norm="ortho", axis=-1) * spread, starts, axis=-1)
            out[..., ly:] = np.add.reduceat(
                scipy.fft.idst(gy, type=2, norm="ortho", axis=-1) * spread, starts, axis=-1)
            out[..., ~active, :, :] = 0.0
            return out

        x = np.zeros_like(b)
        res = b.copy()
        d = res.copy()
        rs = np.einsum("...i,...i->...", res, res)
        stop = 1e-26 * rs
        for _ in range(20 * (2 * ly + 10)):
            live = rs > stop  # converged systems (and b = 0) are frozen
            if not live.any():
                break
            qd = q_apply(d)
            dq = np.einsum("...i,...i->...", d, qd)
            alpha = np.where(live, rs / np.where(live, dq, 1.0), 0.0)[..., None]
            x += alpha * d
            res -= alpha * qd
            rs_new = np.einsum("...i,...i->...", res, res)
            beta = np.where(live, rs_new / np.where(live, rs, 1.0), 0.0)[..., None]
            d = np.where(live[..., None], res + beta * d, 0.0)
            rs = np.where(live, rs_new, rs)
        else:
            raise RuntimeError("channel wall terms: conjugate gradients did not converge")
        return x, b

    # -- application -------------------------------------------------------------------------
    def convolve(self) -> None:
        """``buffer <- G * buffer`` in place (no allocation)."""
        fft = self._fft
        spec, ybuf = self._spec_f, self._ybuf_f
        fft.forward()
        _gather(spec, ybuf, self._start, self._count, self._pos, self._ru, self._rv, self._d,
                self._scratch)
        self._yfft.forward()
        _image_spectral(ybuf, self._wre, self._wim, *self._image)
        self._yfft.backward()
        _scatter(ybuf, spec, self._start, self._count, self._pos, self._ru, self._rv, self._d,
                 self._row_factor, self.lx % 2 == 0, self._scratch)
        fft.backward()
