"""The periodic propagator's conventions (eq. formula_G_inf), each pinned by a number."""

import numpy as np
import pytest

from epmflow.propagators import PeriodicPropagator, eshelby_multipliers, refined_multipliers


@pytest.mark.parametrize(
    ("refine", "xy", "xx"),
    [(1, -0.570410, -0.429346), (2, -0.517864, -0.481892)],
)
def test_block_self_response_64(refine, xy, xx):
    prop = PeriodicPropagator(64, 64, refine=refine, mean_mode="stress")
    r_xy = prop.response("xy", 10, 20)
    r_xx = prop.response("xx", 10, 20)
    assert r_xy[1, 10, 20] == pytest.approx(xy, abs=5e-7)
    assert r_xx[0, 10, 20] == pytest.approx(xx, abs=5e-7)


def test_refine1_self_response_is_kernel_mean():
    g = eshelby_multipliers(64, 64)
    prop = PeriodicPropagator(64, 64, refine=1, mean_mode="stress")
    assert prop.response("xy", 0, 0)[1, 0, 0] == pytest.approx(g[2].mean(), rel=1e-13)
    assert prop.response("xx", 0, 0)[0, 0, 0] == pytest.approx(g[0].mean(), rel=1e-13)


def test_refine2_equals_explicit_subblock_spreading():
    """The folded multipliers equal spreading the event over 2x2 subblocks of a fine grid,
    applying the fine kernel and averaging the response over each block's subblocks."""
    lx, ly, r = 12, 10, 2
    coarse = PeriodicPropagator(lx, ly, refine=r, mean_mode="stress")
    rng = np.random.default_rng(3)
    src = rng.standard_normal((2, ly, lx))
    fast = coarse.apply(src)
    fine_src = np.repeat(np.repeat(src, r, axis=1), r, axis=2)
    g = eshelby_multipliers(r * ly, r * lx, spacing=1.0 / r)
    sh = np.fft.fft2(fine_src)
    fine = np.fft.ifft2(np.stack([g[0] * sh[0] + g[1] * sh[1], g[1] * sh[0] + g[2] * sh[1]])).real
    slow = fine.reshape(2, ly, r, lx, r).mean(axis=(2, 4))
    np.testing.assert_allclose(fast, slow, atol=1e-13)


def test_mean_mode_sets_zero_mode():
    for mode, expected in (("strain", -1.0), ("stress", 0.0)):
        prop = PeriodicPropagator(16, 12, refine=2, mean_mode=mode)
        src = np.ones((2, 12, 16))
        out = prop.apply(src)
        np.testing.assert_allclose(out, expected * src, atol=1e-14)


def test_uniform_field_along_x_of_shear_is_not_relaxed():
    """p = 0, q != 0: a shear field uniform along x produces no shear response (equilibrium
    of each streamline), and no xx response either."""
    ly, lx = 16, 24
    prop = PeriodicPropagator(lx, ly, refine=2, mean_mode="stress")
    y = np.arange(ly)
    src = np.zeros((2, ly, lx))
    src[1] = np.cos(2 * np.pi * 3 * y / ly)[:, None]
    out = prop.apply(src)
    np.testing.assert_allclose(out, 0.0, atol=1e-13)


def test_kernel_real_even_and_mirror_symmetric():
    lx = ly = 32
    prop = PeriodicPropagator(lx, ly, refine=1, mean_mode="stress")
    g = prop.full_multipliers
    # the full-spectrum kernel is real-valued in real space
    for comp in g:
        assert np.abs(np.fft.ifft2(comp).imag).max() < 1e-15
    k = prop.kernel()
    flip_x = lambda a: np.roll(a[:, ::-1], 1, axis=1)  # noqa: E731  (dx -> -dx)
    flip_y = lambda a: np.roll(a[::-1, :], 1, axis=0)  # noqa: E731
    np.testing.assert_allclose(flip_x(k[1, 1]), k[1, 1], atol=1e-15)  # xy-xy even
    np.testing.assert_allclose(flip_x(k[0, 0]), k[0, 0], atol=1e-15)  # xx-xx even
    np.testing.assert_allclose(flip_x(k[0, 1]), -k[0, 1], atol=1e-15)  # cross odd in x
    np.testing.assert_allclose(flip_y(k[0, 1]), -k[0, 1], atol=1e-15)  # and in y
    np.testing.assert_allclose(k[0, 1], k[1, 0], atol=0)  # reciprocity


def test_four_fold_symmetry_and_inverse_square_decay():
    """Far field of an xy event: the continuum Eshelby field cos(4 theta) / (pi r^2).

    On the lattice the Brillouin-zone edge adds a term alternating with the parity of the
    distance, so the smooth part is the mean over r and r + 1."""
    n = 512
    prop = PeriodicPropagator(n, n, refine=1, mean_mode="stress")
    k = prop.kernel()[1, 1]
    # a 90-degree rotation is the transpose (x <-> y) composed with a mirror
    np.testing.assert_allclose(k.T, k, atol=1e-15)
    np.testing.assert_allclose(np.roll(k[::-1, :], 1, axis=0), k, atol=1e-15)
    for r in (8, 16):
        axis = (k[0, r] * r**2 + k[0, r + 1] * (r + 1) ** 2) / 2  # theta = 0
        diag = (k[r, r] * 2 * r**2 + k[r + 1, r + 1] * 2 * (r + 1) ** 2) / 2  # theta = 45 deg
        assert axis == pytest.approx(1 / np.pi, rel=0.01)
        assert diag == pytest.approx(-1 / np.pi, rel=0.01)
    # r^-2: doubling the distance divides the field by 4
    assert k[0, 8] / k[0, 16] == pytest.approx(4.0, rel=0.01)


def test_refined_multipliers_zero_mode_and_nyquist():
    g = refined_multipliers(10, 12, refine=2)
    assert np.all(g[:, 0, 0] == 0.0)
    assert np.all(g[1, :, 6] == 0.0) and np.all(g[1, 5, :] == 0.0)
