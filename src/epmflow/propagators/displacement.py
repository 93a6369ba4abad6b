r"""Displacement fields of the elastic response, for both geometries.

The propagators give strains; the displacement ``u = (u_x, u_y)`` behind them (the induced
velocity of the paper's Fig. 4 and Appendix B, per unit plastic strain) is computed here,
allocating freely: this is an analysis tool, not part of a dynamics step.

Conventions
-----------
Sources are stacks ``(2, ly, lx)`` of plastic strains ``(eps_xx, eps_xy)`` per block (or
plastic stress rates ``2 mu eps_pl_dot``: the result is then the displacement rate times
``2 mu``). Displacements are in block units ``a`` per unit plastic strain. The incompressible
displacement is ``u_x = d_y psi``, ``u_y = -d_x psi`` with the stream function ``psi`` of the
compatible (total) strain, ``eps_xx = d_x d_y psi``, ``eps_xy = (d_y^2 - d_x^2) psi / 2``.

* Block values are means over the block's subblocks of the subblock-centre values (the same
  averaging as the strain response, section "Dynamics of the model and space
  discretisation"); with ``refine = 1`` they are the values at the block centres. For centre
  walls, a wall block's value is the mean over its inner (deformable) half.
* Periodic geometry: the periodic part of u (zero mean over the lattice). Under
  ``mean_mode="stress"`` the total displacement also holds the affine part of the mean strain
  (``G(0) = 0``), which this does not add. On the Nyquist lines the components odd in the
  wavenumber are set to their +-pi average, 0, as for the propagator.
* Channel: for each fine streamwise mode ``p != 0``, ``psi`` is the sine series of
  :mod:`epmflow.propagators.channel` solved with the two wall constraints, so the
  band-limited ``u_x`` (the cosine series, its Nyquist term included) and ``u_y`` vanish on
  the wall lines exactly. For ``p = 0`` (the streamline means) ``u_x`` is integrated from the
  lower wall from the solver's own x-averaged total shear strain,
  ``u_x(y) = 2 int_{y_wall}^{y} (eps_xy^el + eps_xy^pl) dy`` (block-constant strains, so
  ``u_x`` is piecewise linear), independently of the closed form of Appendix B (the tests
  compare the two); its value on the upper wall is zero because the solver's mean shear
  response is ``-<eps_xy^pl>``.
"""

from __future__ import annotations

import numpy as np
import scipy.fft

from .channel import sine_stiffness

__all__ = ["displacement", "line_displacement"]


def _check_source(prop, source) -> np.ndarray:
    source = np.asarray(source, dtype=float)
    if source.shape != (2, prop.ly, prop.lx):
        raise ValueError(f"source must have shape (2, {prop.ly}, {prop.lx})")
    return source


def displacement(prop, source) -> np.ndarray:
    """Displacement at the blocks induced by a plastic strain field.

    Parameters
    ----------
    prop : PeriodicPropagator or ChannelPropagator
    source : array_like, shape (2, ly, lx)
        Plastic strain ``(eps_xx, eps_xy)`` of each block.

    Returns
    -------
    ndarray, shape (2, ly, lx)
        ``(u_x, u_y)`` in block units per unit plastic strain (block means, see the module
        docstring).
    """
    source = _check_source(prop, source)
    if prop.geometry == "periodic":
        return _periodic_displacement(prop, source)
    if prop.geometry == "channel":
        fine = _channel_fine(prop, source)
        return _channel_block_means(prop, fine)
    raise ValueError(f"no displacement for geometry {prop.geometry!r}")


# -- periodic ---------------------------------------------------------------------------------

def _periodic_displacement(prop, source: np.ndarray) -> np.ndarray:
    r, lx, ly = prop.refine, prop.lx, prop.ly
    nx, ny = r * lx, r * ly
    p = 2.0 * np.pi * np.fft.fftfreq(nx, d=1.0 / r)[None, :]
    q = 2.0 * np.pi * np.fft.fftfreq(ny, d=1.0 / r)[:, None]
    k4 = (p * p + q * q) ** 2
    k4[0, 0] = 1.0
    # psi = w.s / (k^4 / 4), w = (-p q, (p^2 - q^2) / 2); u_x = i q psi, u_y = -i p psi
    a_xx = -4.0 * p * q / k4
    a_xy = 2.0 * (p * p - q * q) / k4
    ux_xx, ux_xy = 1j * q * a_xx, 1j * q * a_xy
    uy_xx, uy_xy = -1j * p * a_xx, -1j * p * a_xy
    for arr in (ux_xx, ux_xy, uy_xx, uy_xy):
        arr[0, 0] = 0.0
    if nx % 2 == 0:  # odd in p: ux_xx, uy_xx, uy_xy
        for arr in (ux_xx, uy_xx, uy_xy):
            arr[:, nx // 2] = 0.0
    if ny % 2 == 0:  # odd in q: ux_xx, ux_xy, uy_xx
        for arr in (ux_xx, ux_xy, uy_xx):
            arr[ny // 2, :] = 0.0
    fine = np.repeat(np.repeat(source, r, axis=1), r, axis=2)
    s = np.fft.fft2(fine)
    u = np.stack([np.fft.ifft2(ux_xx * s[0] + ux_xy * s[1]).real,
                  np.fft.ifft2(uy_xx * s[0] + uy_xy * s[1]).real])
    return u.reshape(2, ly, r, lx, r).mean(axis=(2, 4))


# -- channel ----------------------------------------------------------------------------------

def _channel_modes(prop, source: np.ndarray):
    """Stream-function coefficients per fine streamwise mode, and the p = 0 profile.

    Returns
    -------
    p : ndarray, shape (nx,)
        Fine streamwise wavenumbers (``nx = refine * lx``).
    psi : ndarray, shape (nx, N), complex
        ``psi_n`` of ``sin(q_n (y - y_wall))``, n = 1..N, for ``p != 0`` (0 for ``p = 0``).
    edges : ndarray, shape (N + 1,)
        Subrow edges (block units); ``ux0`` (N + 1,) the x-averaged ``u_x`` there.
    """
    r, lx = prop.refine, prop.lx
    n, width, rows = prop.n_fine, prop.width, prop.fine_rows
    y0 = prop.wall_positions[0]
    nx = r * lx
    fine = np.repeat(source[:, rows, :], r, axis=2)  # (2, N, nx)
    f = np.fft.fft(fine, axis=-1)  # fine streamwise modes
    p = 2.0 * np.pi * np.fft.fftfreq(nx, d=1.0 / r)
    q, stiff = sine_stiffness(p, n, width)  # (N,), (nx, N)
    xc = np.zeros((nx, n), dtype=complex)  # sum_k cos_n(k) s_xx(k), n = 1..N (0 at N)
    xc[:, :-1] = (scipy.fft.dct(f[0].real, type=2, axis=0)
                  + 1j * scipy.fft.dct(f[0].imag, type=2, axis=0)).T[:, 1:] / 2.0
    ys = (scipy.fft.dst(f[1].real, type=2, axis=0)
          + 1j * scipy.fft.dst(f[1].imag, type=2, axis=0)).T / 2.0
    pc = p[:, None]
    psi = (-1j * pc * q * xc + (pc * pc - q * q) / 2.0 * ys) / stiff  # free (image) solution
    nn = np.arange(1, n + 1)
    for parity in (0, 1):  # wall constraints, sum_{n in set} q_n psi_n = 0
        mask = nn % 2 == parity
        e = np.where(mask, q * q / stiff, 0.0).sum(axis=1)
        lam = np.where(mask, q * psi, 0.0).sum(axis=1) / e
        psi = psi - np.where(mask, q / stiff, 0.0) * lam[:, None]
    psi[p == 0.0] = 0.0
    # p = 0: integrate the solver's x-averaged total shear strain from the lower wall
    resp = prop.apply(source)
    e_tot = (resp[1] + source[1]).mean(axis=1)  # (ly,)
    h = 1.0 / r
    edges = y0 + h * np.arange(n + 1)
    ux0 = np.concatenate([[0.0], np.cumsum(2.0 * h * e_tot[rows])])
    return p, psi, edges, ux0


def _channel_fine(prop, source: np.ndarray) -> np.ndarray:
    """``(u_x, u_y)`` at the subblock centres of the medium, shape (2, N, nx)."""
    p, psi, edges, ux0 = _channel_modes(prop, source)
    n = prop.n_fine
    q = np.pi * np.arange(1, n + 1) / prop.width
    nx = p.size
    # u_x = sum q_n psi_n cos_n (the Nyquist cosine vanishes at the samples): DCT-III
    a = np.zeros((nx, n), dtype=complex)
    a[:, 1:] = (q * psi)[:, :-1] / 2.0
    ux_hat = (scipy.fft.dct(a.real, type=3, axis=1) + 1j * scipy.fft.dct(a.imag, type=3, axis=1))
    # u_y = -i p sum psi_n sin_n: DST-III (Nyquist entry not halved)
    b = (-1j * p[:, None]) * psi
    b[:, :-1] /= 2.0
    uy_hat = (scipy.fft.dst(b.real, type=3, axis=1) + 1j * scipy.fft.dst(b.imag, type=3, axis=1))
    if nx % 2 == 0:  # fine Nyquist column (p = +-r pi): the +-p average, the real part
        ux_hat[nx // 2] = ux_hat[nx // 2].real
        uy_hat[nx // 2] = uy_hat[nx // 2].real
    ux = np.fft.ifft(ux_hat.T, axis=-1).real
    uy = np.fft.ifft(uy_hat.T, axis=-1).real
    centres = 0.5 * (ux0[1:] + ux0[:-1])  # p = 0 part at the subrow centres (linear inside)
    ux = ux + centres[:, None]
    return np.stack([ux, uy])


def _channel_block_means(prop, fine: np.ndarray) -> np.ndarray:
    r, lx, ly = prop.refine, prop.lx, prop.ly
    cols = fine.reshape(2, prop.n_fine, lx, r).mean(axis=-1)
    out = np.zeros((2, ly, lx))
    np.add.at(out, (slice(None), prop.fine_rows), cols)
    counts = np.bincount(prop.fine_rows, minlength=ly).astype(float)
    return out / counts[None, :, None]


def line_displacement(prop, source, y) -> np.ndarray:
    """Channel displacement on lines ``y = const`` (block units, any y between the walls).

    Evaluates the band-limited fields: for ``p != 0`` the cosine series of ``u_x`` (Nyquist
    term included) and the sine series of ``u_y``; for ``p = 0`` the piecewise-linear
    integral of the solver's x-averaged shear strain. Along x the values are block means.
    On the wall lines (``prop.wall_positions``) both components vanish to round-off.

    Parameters
    ----------
    prop : ChannelPropagator
    source : array_like, shape (2, ly, lx)
    y : array_like, shape (ny,)

    Returns
    -------
    ndarray, shape (2, ny, lx)
    """
    if prop.geometry != "channel":
        raise ValueError("line_displacement is defined for the channel geometry")
    source = _check_source(prop, source)
    y = np.atleast_1d(np.asarray(y, dtype=float))
    p, psi, edges, ux0 = _channel_modes(prop, source)
    n, r, lx = prop.n_fine, prop.refine, prop.lx
    q = np.pi * np.arange(1, n + 1) / prop.width
    yy = (y - prop.wall_positions[0])[:, None]
    cos = np.cos(q * yy)  # (ny, N)
    sin = np.sin(q * yy)
    ux_hat = (q * psi) @ cos.T  # (nx, ny)
    uy_hat = (-1j * p[:, None] * psi) @ sin.T
    if p.size % 2 == 0:
        k = p.size // 2
        ux_hat[k] = ux_hat[k].real
        uy_hat[k] = uy_hat[k].real
    ux = np.fft.ifft(ux_hat.T, axis=-1).real
    uy = np.fft.ifft(uy_hat.T, axis=-1).real
    ux = ux + np.interp(y, edges, ux0)[:, None]
    u = np.stack([ux, uy]).reshape(2, y.size, lx, r).mean(axis=-1)
    return u
