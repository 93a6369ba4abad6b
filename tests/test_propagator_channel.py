"""The channel propagator (no-slip walls; paper: "Implementation of parallel confining walls",
Appendix A): each test pins a number or an invariant.

Two independent references are built here: the paper's construction carried out literally on
the doubled subblock lattice (image events, 2D FFT, explicit line forces on both walls, a dense
2 x 2 solve per streamwise mode), and the continuum clamped channel (free-line Green function
of (D^2 - p^2)^2 plus four homogeneous modes, MODEL.md) with square eigenstrains.
"""

import tracemalloc

import numpy as np
import pytest

from epmflow.propagators import (
    GEOMETRIES,
    ChannelPropagator,
    PeriodicPropagator,
    build_propagator,
    eshelby_multipliers,
)
from epmflow.propagators.displacement import displacement, line_displacement
from epmflow.propagators.fft import available_backends

CASES = [(8, 6, 1, "boundary"), (7, 5, 1, "boundary"), (8, 6, 2, "boundary"),
         (9, 4, 3, "boundary"), (8, 4, 3, "boundary"), (6, 5, 2, "centre"),
         (6, 5, 4, "centre")]


# -- references -----------------------------------------------------------------------------

def _fine_rows(ly, r, walls):
    if walls == "boundary":
        return np.repeat(np.arange(ly), r)
    return np.concatenate([np.zeros(r // 2, int), np.repeat(np.arange(1, ly - 1), r),
                           np.full(r // 2, ly - 1)])


def doubled_domain_response(source, refine, walls):
    """The paper's construction, literally: subblock lattice of the medium, image events
    ``(s_xx, -s_xy)`` at ``(x, -y)`` on the doubled domain ``[-L, L]``, periodic response by
    2D FFT, then per streamwise mode two x-directed line forces (Oseen tensor, band-limited
    on the doubled lattice with the Nyquist wavenumber split +-) solving ``u_x = 0`` on
    both walls; the streamwise mean is exact equilibrium. Block values are subblock means."""
    _, ly, lx = source.shape
    r, h = refine, 1.0 / refine
    rows = _fine_rows(ly, r, walls)
    n = rows.size
    length = n * h
    nx = r * lx
    fine = np.repeat(source[:, rows, :], r, axis=2)
    dbl = np.zeros((2, 2 * n, nx))
    dbl[:, n:] = fine
    dbl[0, :n] = fine[0, ::-1]
    dbl[1, :n] = -fine[1, ::-1]
    yk = (np.arange(-n, n) + 0.5) * h
    g = eshelby_multipliers(2 * n, nx, spacing=h)
    s2 = np.fft.fft2(dbl)
    img = np.fft.ifft2(np.stack([g[0] * s2[0] + g[1] * s2[1], g[1] * s2[0] + g[2] * s2[1]])).real
    q = np.concatenate([np.pi * np.arange(-n + 1, n) / length, [np.pi / h, -np.pi / h]])
    wq = np.concatenate([np.ones(2 * n - 1), [0.5, 0.5]])
    ana = np.exp(-1j * np.outer(q, yk))
    sx = np.fft.fft(dbl, axis=-1)
    out = np.fft.fft(img, axis=-1)
    walls_y = np.array([0.0, length])

    def synth(coef, y):
        return (wq * coef * np.exp(1j * np.outer(y, q))).sum(axis=-1) / (2 * n)

    for mi, p in enumerate(2 * np.pi * np.fft.fftfreq(nx, d=h)):
        if p == 0.0:
            continue
        k4 = (p * p + q * q) ** 2
        sh = ana @ sx[:, :, mi].T
        psi = (-p * q * sh[:, 0] + (p * p - q * q) / 2 * sh[:, 1]) / (k4 / 4)
        slip = synth(1j * q * psi, walls_y)
        a = np.zeros((2, 2), complex)
        fields = []
        for c, yw in enumerate(walls_y):
            ph = np.exp(-1j * q * yw)
            ux_f = q * q / k4 * ph  # Oseen: u_x = f q^2 / k^4
            a[:, c] = synth(ux_f, walls_y)
            fields.append(np.stack([synth(1j * p * ux_f, yk),
                                    synth(1j * q * (q * q - p * p) / (2 * k4) * ph, yk)]))
        f = np.linalg.solve(a, -slip)
        out[:, :, mi] += f[0] * fields[0] + f[1] * fields[1]
    resp = np.fft.ifft(out, axis=-1).real[:, n:]
    resp -= resp.mean(axis=-1, keepdims=True)  # p = 0: exact equilibrium
    mean_x = fine.mean(axis=-1)
    resp[0] -= mean_x[0][:, None]
    resp[1] -= mean_x[1].mean()
    blocks = np.zeros((2, ly, lx))
    np.add.at(blocks, (slice(None), rows), resp.reshape(2, n, lx, r).mean(axis=-1))
    return blocks / np.bincount(rows, minlength=ly)[None, :, None]


def _green(z, k):
    """Second antiderivative, antiderivative, value, first and second derivative of the
    free-line Green function ``(1 + k|z|) exp(-k|z|) / (4 k^3)`` of ``(D^2 - k^2)^2``."""
    a = np.abs(z)
    e = np.exp(-k * a)
    s = np.where(z >= 0, 1.0, -1.0)
    step = (z >= 0).astype(float)
    return np.stack([z * step / k**4 + (3 + k * a) * e / (4 * k**5),
                     step / k**4 - s * (2 + k * a) * e / (4 * k**4),
                     (1 + k * a) * e / (4 * k**3), -z * e / (4 * k),
                     -(1 - k * a) * e / (4 * k)])


def _homogeneous(y, k, length):
    """Antiderivative, value, derivative of e^{-ky}, ky e^{-ky}, e^{-k(L-y)}, k(L-y) e^{-k(L-y)}."""
    e1, e2 = np.exp(-k * y), np.exp(-k * (length - y))
    ky, kl = k * y, k * (length - y)
    return np.stack([np.stack([-e1 / k, e1, -k * e1]),
                     np.stack([-(ky + 1) * e1 / k, ky * e1, k * (1 - ky) * e1]),
                     np.stack([e2 / k, e2, k * e2]),
                     np.stack([(kl + 1) * e2 / k, kl * e2, k * (kl - 1) * e2])])


def continuum_strip_operator(p, edges):
    """Continuum clamped channel ``[0, L]`` (``L = edges[-1]``), streamwise wavenumbers ``p``
    (P,), nonzero: elastic strain (xx, xy) averaged over the strips ``[edges[j], edges[j+1]]``
    per unit eigenstrain (xx or xy) on strip j0. Solves (D^2 - p^2)^2 psi = 2 (D^2 + p^2)
    s_xy + 4 i p D s_xx, psi = D psi = 0 on both walls. Returns (P, 2, n, 2, n) complex."""
    p = np.asarray(p, float)[:, None, None]
    k = np.abs(p)
    edges = np.asarray(edges, float)
    length, n = edges[-1], edges.size - 1
    width = np.diff(edges)
    ends = np.array([0.0, length])
    hw = _homogeneous(ends, k, length)[:, :, :, 0, :]  # (4, 3, P, 2)
    mat = np.stack([hw[:, 1, :, 0], hw[:, 2, :, 0], hw[:, 1, :, 1], hw[:, 2, :, 1]])
    mat = np.moveaxis(mat, -1, 0)  # (P, equation, mode)
    he = _homogeneous(edges, k, length)[:, :, :, 0, :]  # (4, 3, P, n + 1)
    out = np.zeros((p.shape[0], 2, n, 2, n), complex)

    def particular(y, cxx, cxy):
        """psi_p = sum over strip edges of +-[4 i p s_xx g + 2 s_xy g' + 2 p^2 s_xy Gamma]:
        (antiderivative, value, derivative) at y, shape (3, P, n_src, ny)."""
        res = 0.0
        for side, sg in ((edges[:-1], 1.0), (edges[1:], -1.0)):
            g = _green(y[None, None, :] - side[None, :, None], k)  # (5, P, n, ny)
            res = res + sg * (4j * p * cxx * g[1:4] + 2 * cxy * g[2:5]
                              + 2 * p * p * cxy * g[0:3])
        return res

    for comp, (cxx, cxy) in enumerate(((1.0, 0.0), (0.0, 1.0))):
        pw = particular(ends, cxx, cxy)
        rhs = -np.stack([pw[1, ..., 0], pw[2, ..., 0], pw[1, ..., 1], pw[2, ..., 1]], axis=-1)
        coef = np.linalg.solve(mat[:, None], rhs[..., None])[..., 0]  # (P, n_src, 4)
        tot = particular(edges, cxx, cxy) + sum(coef[None, :, :, i, None] * he[i][:, :, None, :]
                                      for i in range(4))
        mean = (tot[:, :, :, 1:] - tot[:, :, :, :-1]) / width  # strip means of psi', psi'', psi'''
        pp = p[:, :, :1]
        exx = 1j * pp * mean[1]
        exy = (mean[2] + pp * pp * mean[0]) / 2
        eye = np.eye(n)[None]
        out[:, 0, :, comp, :] = np.swapaxes(exx - (eye if comp == 0 else 0), 1, 2)
        out[:, 1, :, comp, :] = np.swapaxes(exy - (eye if comp == 1 else 0), 1, 2)
    return out


def lattice_mode_operator(prop, m):
    """Block-row operator (2, ly, 2, ly) of streamwise mode m, probed with row sources."""
    ly, lx = prop.ly, prop.lx
    p = 2 * np.pi * m / lx
    x = np.arange(lx) + 0.5
    k = np.zeros((2, ly, 2, ly), complex)
    for c in range(2):
        for j0 in range(ly):
            s1 = np.zeros((2, ly, lx))
            s2 = np.zeros((2, ly, lx))
            s1[c, j0] = np.cos(p * x)
            s2[c, j0] = np.sin(p * x)
            resp = prop.apply(s1) + 1j * prop.apply(s2)
            k[:, :, c, j0] = (resp * np.exp(-1j * p * x)).mean(axis=-1)
    return k


def full_matrix(prop):
    ly, lx = prop.shape
    cols = []
    for c in range(2):
        for j in range(ly):
            for i in range(lx):
                s = np.zeros((2, ly, lx))
                s[c, j, i] = 1.0
                cols.append(prop.apply(s).ravel())
    return np.array(cols).T


def mirror_y(f):
    """y -> L - y: rows reversed, xy changes sign."""
    out = f[:, ::-1, :].copy()
    out[1] *= -1
    return out


def mirror_x(f, col):
    """x -> -x about the centre of column col: xy changes sign."""
    lx = f.shape[-1]
    idx = (2 * col - np.arange(lx)) % lx
    out = f[:, :, idx].copy()
    out[1] *= -1
    return out


def appendix_b(gamma, row_width):
    """Appendix B: v(y0) = sum_{below} gamma w + gamma(y0) w0 / 2 - (y0 / L) sum gamma w."""
    total = np.sum(gamma * row_width)
    below = np.concatenate([[0.0], np.cumsum(gamma * row_width)[:-1]])
    y0 = np.concatenate([[0.0], np.cumsum(row_width)[:-1]]) + row_width / 2
    return below + gamma * row_width / 2 - y0 / row_width.sum() * total


# -- the tests ------------------------------------------------------------------------------

@pytest.mark.parametrize(("lx", "ly", "refine", "walls"), CASES)
def test_equals_the_explicit_doubled_domain_construction(lx, ly, refine, walls):
    """The fast operator with the lattice wall kernel (DCT/DST, folded multipliers, rank-1
    wall terms) equals the paper's construction done literally on the subblock lattice (line
    forces band-limited on the doubled lattice), to round-off. The continuum kernel shares
    everything but the wall terms (tested below against the continuum)."""
    rng = np.random.default_rng(lx * 100 + ly * 10 + refine)
    src = rng.standard_normal((2, ly, lx))
    fast = ChannelPropagator(lx, ly, refine=refine, walls=walls,
                             wall_kernel="lattice").apply(src)
    slow = doubled_domain_response(src, refine, walls)
    np.testing.assert_allclose(fast, slow, atol=2e-14 * np.abs(slow).max())


@pytest.mark.parametrize(("walls", "kernel", "errors", "far_errors"), [
    ("boundary", "continuum", (1.262e-2, 4.233e-3, 1.323e-3), (1.921e-3, 4.89e-4, 1.22e-4)),
    ("centre", "continuum", (3.841e-2, 5.06e-3, 1.78e-3), (4.198e-3, 6.21e-4, 1.564e-4)),
    ("boundary", "lattice", (2.39e-2, 1.26e-2, 6.44e-3), (8.51e-3, 4.13e-3, 2.02e-3)),
    ("centre", "lattice", (5.275e-2, 1.789e-2, 1.046e-2), (1.571e-2, 5.88e-3, 2.85e-3)),
])
def test_converges_to_the_continuum_clamped_channel(walls, kernel, errors, far_errors):
    """Streamwise mode m = 1 of a 16 x 8 lattice against the continuum clamped channel with
    square eigenstrains (strip source, strip mean; x aliases p + 2 pi a weighted by
    sinc^2), refine 2, 4, 8: the largest deviation over all row pairs (self-responses
    included) and over rows two or more apart. Continuum wall kernel: the far part falls at
    second order (x 3.9 to 4 per doubling), the near part faster than first order; lattice
    kernel: both at first order (the far part about 0.017 / refine)."""
    lx, ly, m = 16, 8, 1
    p = 2 * np.pi * m / lx + 2 * np.pi * np.arange(-200, 201)
    weights = np.sinc(p / (2 * np.pi)) ** 2
    if walls == "boundary":
        edges = np.arange(ly + 1.0)
    else:
        edges = np.concatenate([[0.0], np.arange(0.5, ly - 1.0), [ly - 1.0]])
    cont = np.einsum("a,aijkl->ijkl", weights, continuum_strip_operator(p, edges))
    far = np.abs(np.subtract.outer(np.arange(ly), np.arange(ly))) >= 2
    got, got_far = [], []
    for r in (2, 4, 8):
        prop = ChannelPropagator(lx, ly, refine=r, walls=walls, wall_kernel=kernel)
        diff = np.abs(lattice_mode_operator(prop, m) - cont)
        got.append(diff.max())
        got_far.append(diff.transpose(0, 2, 1, 3)[:, :, far].max())
    np.testing.assert_allclose(got, errors, rtol=0.02)
    np.testing.assert_allclose(got_far, far_errors, rtol=0.02)
    assert got[0] / got[1] > 1.6 and got[1] / got[2] > 1.6
    if kernel == "continuum":
        assert got_far[0] / got_far[1] > 3.5 and got_far[1] / got_far[2] > 3.5


def _band_ratio(lat, ref, row, col, dmin, dmax=np.inf):
    """Least-squares ratio lattice / continuum over the receivers (both components) at
    distance ``dmin <= d < dmax`` blocks from the event."""
    ly, lx = lat.shape[1:]
    yy, xx = np.mgrid[0:ly, 0:lx]
    d = np.hypot(yy - row, xx - col)
    sel = (d >= dmin) & (d < dmax)
    a, b = lat[:, sel], ref[:, sel]
    return (a * b).sum() / (b * b).sum()


def continuum_event_response(lx, ly, row, col, comp, walls):
    """Continuum block-averaged response (2, ly, lx) of a unit square eigenstrain on block
    (row, col) between clamped walls (the half wall blocks of centre walls as strips of width
    1/2), x aliases p + 2 pi a (|a| <= 30, sinc^2 weights; converged to 1e-7), p = 0 exact."""
    if walls == "boundary":
        edges = np.arange(ly + 1.0)
    else:
        edges = np.concatenate([[0.0], np.arange(0.5, ly - 1.0), [ly - 1.0]])
    c = 0 if comp == "xx" else 1
    spec = np.zeros((2, ly, lx), complex)
    ms = np.fft.fftfreq(lx, 1.0 / lx).astype(int)
    a = np.arange(-30, 31)
    for mi, m in enumerate(ms):
        if m == 0:
            if c == 0:
                spec[0, row, mi] = -1.0
            else:
                spec[1, :, mi] = -np.diff(edges)[row] / edges[-1]
            continue
        p = 2 * np.pi * m / lx + 2 * np.pi * a
        op = continuum_strip_operator(p, edges)[:, :, :, c, row]
        spec[:, :, mi] = np.einsum("a,aij->ij", np.sinc(p / (2 * np.pi)) ** 2, op)
    phase = np.exp(2j * np.pi * np.outer(ms, np.arange(lx) - col) / lx)
    return (spec @ phase).real / lx


@pytest.mark.parametrize(("walls", "ly", "row", "comp", "ratios"), [
    ("boundary", 8, 0, "xx", (1.0077, 1.0041)),
    ("boundary", 8, 0, "xy", (1.0062, 1.0001)),
    ("boundary", 8, 1, "xx", (1.0073, 1.0022)),
    ("boundary", 8, 1, "xy", (1.0130, 1.0000)),
    ("centre", 9, 0, "xx", (1.0085, 0.9277)),
    ("centre", 9, 0, "xy", (0.9936, 0.9723)),
    ("centre", 9, 1, "xx", (0.9992, 0.9776)),
    ("centre", 9, 1, "xy", (1.0045, 0.9716)),
])
def test_wall_events_far_field_matches_the_continuum(walls, ly, row, comp, ratios):
    """Default resolution (refine 2), lx = 32: the response to an event in the wall row or
    next to it, against the continuum clamped channel, least-squares ratio over receivers at
    4-8 blocks and at >= 8 blocks. Boundary walls: within 1.3 % (the lattice wall kernel:
    0.84 and 0.78 for a wall-row xx event); centre walls: within 1 % at 4-8 blocks and 7.5 %
    beyond (the half wall block's far field; 1 % at refine 4, docs/walls.md)."""
    lx, col = 32, 16
    ref = continuum_event_response(lx, ly, row, col, comp, walls)
    lat = ChannelPropagator(lx, ly, refine=2, walls=walls).response(comp, row, col)
    got = (_band_ratio(lat, ref, row, col, 4, 8), _band_ratio(lat, ref, row, col, 8))
    np.testing.assert_allclose(got, ratios, atol=3e-4)
    assert abs(got[0] - 1) < 0.015 and abs(got[1] - 1) < (0.015 if walls == "boundary" else 0.08)
    if (walls, row, comp) == ("boundary", 0, "xx"):  # the issue: the lattice kernel's deficit
        old = ChannelPropagator(lx, ly, refine=2, wall_kernel="lattice").response(comp, row, col)
        assert _band_ratio(old, ref, row, col, 4, 8) < 0.85


@pytest.mark.slow
def test_wall_events_far_field_converges_at_second_order():
    """lx 64, ly 16 (the issue's case), wall-row and next-to-wall events, xx and xy: the
    deviation of the least-squares ratio (receivers >= 4 blocks away) from 1 falls about
    4x from refine 2 to 4 to 8; within 1 % at refine 2."""
    lx, ly, col = 64, 16, 32
    for row in (0, 1):
        for comp in ("xx", "xy"):
            ref = continuum_event_response(lx, ly, row, col, comp, "boundary")
            dev = [abs(_band_ratio(ChannelPropagator(lx, ly, refine=r).response(comp, row, col),
                                   ref, row, col, 4) - 1) for r in (2, 4, 8)]
            assert dev[0] < 0.01
            assert dev[0] / dev[1] > 3.5 and dev[1] / dev[2] > 3.5


def test_closed_forms_of_the_wall_series():
    """The closed forms behind the continuum wall kernel equal the sums (10^6 terms; the tails
    of H at theta = 0 and of f, -1/M and +1/M, added)."""
    from epmflow.propagators.channel import _line_force_series

    n = np.arange(1, 1_000_001, dtype=float)
    theta = np.array([0.0, 0.3, 2.0, 3.1, 5.0])
    for a in (0.05, 0.7, 3.0, 40.0):
        big_f, big_h, f = _line_force_series(theta, np.array([a]))
        den = (n * n + a * a) ** 2
        for k, th in enumerate(theta):
            assert big_f[0, k] == pytest.approx((n * np.sin(n * th) / den).sum(), abs=1e-12)
            tail = -1.0 / n[-1] if th == 0.0 else 0.0  # sum_{n > M} -1/n^2 at theta = 0
            assert big_h[0, k] == pytest.approx(((a * a - n * n) * np.cos(n * th) / den).sum()
                                                + tail, abs=1e-11)
        assert f[0] == pytest.approx((n * n / den).sum() + 1.0 / n[-1], rel=1e-11)


@pytest.mark.parametrize(("refine", "walls"), [(1, "boundary"), (2, "boundary"), (2, "centre")])
def test_no_slip_on_the_walls(refine, walls):
    """u = 0 on both wall lines: the band-limited u_x (cosine series, Nyquist term included)
    and u_y for p != 0, and the integrated line displacement for p = 0, to round-off."""
    lx, ly = 12, 9
    rng = np.random.default_rng(7)
    prop = ChannelPropagator(lx, ly, refine=refine, walls=walls)
    src = rng.standard_normal((2, ly, lx))
    on_walls = line_displacement(prop, src, np.array(prop.wall_positions))
    inside = line_displacement(prop, src, np.linspace(*prop.wall_positions, 7)[1:-1])
    assert np.abs(inside).max() > 0.1
    assert np.abs(on_walls).max() < 1e-14 * np.abs(inside).max()
    # the block displacement is the subblock mean of the same fields
    centres = displacement(prop, src)
    if refine == 1:
        np.testing.assert_allclose(line_displacement(prop, src, np.arange(ly) + 0.5), centres,
                                   atol=1e-14)


@pytest.mark.parametrize(("refine", "walls"), [(1, "boundary"), (2, "boundary"), (2, "centre")])
def test_streamline_mean_of_the_shear_response_is_uniform(refine, walls):
    """Unit xy event anywhere: the x-average of the xy response is the same on every row,
    -a / (lx L) (a: the event's area in the medium, L the distance between the walls);
    summed over all blocks (area weighted) the response to a unit xy or xx event is -a.
    The x-averaged xx response is -s_xx averaged along x on the same row."""
    lx, ly = 10, 7
    prop = ChannelPropagator(lx, ly, refine=refine, walls=walls)
    area = prop.row_area
    width = prop.wall_positions[1] - prop.wall_positions[0]
    for row, col in ((0, 0), (1, 3), (3, 5), (ly - 1, 9)):
        a = area[row]
        resp = prop.response("xy", row, col)
        np.testing.assert_allclose(resp[1].mean(axis=1), -a / (lx * width), rtol=1e-13)
        assert (resp[1] * area[:, None]).sum() == pytest.approx(-a, rel=1e-13)
        resp = prop.response("xx", row, col)
        assert (resp[0] * area[:, None]).sum() == pytest.approx(-a, rel=1e-13)
        assert np.abs((resp[1] * area[:, None]).sum()) < 1e-14
    src = np.random.default_rng(1).standard_normal((2, ly, lx))
    np.testing.assert_allclose(prop.apply(src)[0].mean(axis=1), -src[0].mean(axis=1),
                               atol=1e-14)


@pytest.mark.parametrize(("lx", "ly", "refine", "walls"),
                         [(8, 6, 1, "boundary"), (9, 7, 2, "boundary"), (8, 7, 2, "centre")])
def test_mirror_symmetries(lx, ly, refine, walls):
    """y -> L - y (an event on row j vs row ly-1-j: xy changes sign, xx does not) and x -> -x
    about an event's column commute with the propagator."""
    prop = ChannelPropagator(lx, ly, refine=refine, walls=walls)
    rng = np.random.default_rng(3)
    src = rng.standard_normal((2, ly, lx))
    out = prop.apply(src)
    np.testing.assert_allclose(prop.apply(mirror_y(src)), mirror_y(out), atol=1e-14)
    np.testing.assert_allclose(prop.apply(mirror_x(src, 2)), mirror_x(out, 2), atol=1e-14)
    for comp in ("xx", "xy"):
        a = prop.response(comp, 1, 3)
        b = prop.response(comp, ly - 2, 3)
        sign = 1.0 if comp == "xx" else -1.0
        np.testing.assert_allclose(mirror_y(a), sign * b, atol=1e-15)


@pytest.mark.parametrize("kernel", ["continuum", "lattice"])
@pytest.mark.parametrize(("lx", "ly", "refine", "walls"),
                         [(8, 6, 1, "boundary"), (8, 5, 2, "boundary"), (8, 6, 2, "boundary"),
                          (8, 4, 3, "boundary"), (7, 6, 2, "centre"), (6, 5, 4, "centre")])
def test_reciprocity_and_spectrum(lx, ly, refine, walls, kernel):
    """G_ab(A <- B) = G_ba(B <- A) (area weighted for the half wall blocks of centre walls),
    and the eigenvalues lie in [-1, 0] (G = P - 1 with P a contraction onto compatible
    strains; for the continuum kernel kept by the per-mode bound on its wall terms, without
    which the lowest eigenvalue is -1.013 at refine 2 and -1.13 at refine 1); the subspace
    of strains left untouched (eigenvalue 0) is non-trivial."""
    prop = ChannelPropagator(lx, ly, refine=refine, walls=walls, wall_kernel=kernel)
    g = full_matrix(prop)
    w = np.tile(np.repeat(prop.row_area, lx), 2)
    sym = w[:, None] * g
    assert np.abs(sym - sym.T).max() < 1e-15 * 10
    ev = np.linalg.eigvalsh(np.sqrt(w)[:, None] * g / np.sqrt(w)[None, :])
    assert ev.min() > -1 - 1e-13 and ev.max() < 1e-13
    assert np.sum(ev > -1e-12) > 0 and np.sum(ev < -1 + 1e-12) > 0


def _central_diff(r, ly, lx=32, kernel="continuum"):
    def fluct(a):  # the streamwise mean is exact and geometry-specific: compare the rest
        return a - a.mean(axis=-1, keepdims=True)
    per = PeriodicPropagator(lx, 1024, refine=r, mean_mode="stress")
    ch = ChannelPropagator(lx, ly, refine=r, wall_kernel=kernel)
    j = ly // 2
    return max(np.abs(fluct(ch.response(c, j, 16))[:, j - 2:j + 3, 14:19]
                      - fluct(per.response(c, 512, 16))[:, 510:515, 14:19]).max()
               for c in ("xx", "xy"))


def test_tends_to_the_periodic_response_far_from_the_walls():
    """Central-row event, 5 x 5 neighbourhood, fluctuating (p != 0) part, lx = 32: the
    difference from the periodic lattice (lx x 1024) shrinks as the channel widens. With
    refine 2 it falls like exp(-2 pi d / lx) (continuum behaviour); with refine 1 like
    ly^-2 (the block lattice kernel has a kink at the Brillouin-zone edge, so its tails
    along y are algebraic, and the image event sits ly away). The lattice wall kernel gave
    5.99e-3, 7.49e-4, 6.66e-6 and 1.419e-3, 1.683e-4, 4.19e-5."""
    d2 = [_central_diff(2, ly) for ly in (16, 32, 64)]
    np.testing.assert_allclose(d2, [5.80e-3, 7.29e-4, 6.60e-6], rtol=0.03)
    d1 = [_central_diff(1, ly) for ly in (32, 64, 128)]
    np.testing.assert_allclose(d1, [7.42e-4, 1.667e-4, 4.17e-5], rtol=0.03)
    assert _central_diff(1, 32, kernel="lattice") == pytest.approx(1.419e-3, rel=0.03)


@pytest.mark.parametrize(("refine", "kernel", "ratios"), [
    (1, "continuum", (1.2811, 1.0996, 1.0387, 1.0217, 1.0130)),
    (2, "continuum", (1.4276, 1.1190, 1.0478, 1.0253, 1.0158)),
    (1, "lattice", (1.3176, 1.2065, 1.0538, 1.0255, 1.0154)),
    (2, "lattice", (1.3943, 1.1420, 1.0526, 1.0270, 1.0166)),
])
def test_self_response_is_larger_next_to_a_wall(refine, kernel, ratios):
    """|G_xy,xy(self)| per row / bulk (periodic 64 x 256), lx = 64, ly = 32 (paper Fig. 3; the
    paper quotes about 1.35 at the wall for its discretisation; both kernels tend to 1.42 at
    the wall, the continuum one from above: 1.4243 and 1.4223 at refine 4 and 8): rows 0-4
    pinned, mirror symmetric, above the bulk everywhere and decreasing from the wall to the
    centre."""
    lx, ly = 64, 32
    prop = ChannelPropagator(lx, ly, refine=refine, wall_kernel=kernel)
    bulk = PeriodicPropagator(lx, 256, refine=refine, mean_mode="stress").response(
        "xy", 0, 0)[1, 0, 0]
    prof = np.array([prop.response("xy", j, 5)[1, j, 5] for j in range(ly)]) / bulk
    np.testing.assert_allclose(prof[:5], ratios, atol=2e-4)
    np.testing.assert_allclose(prof, prof[::-1], atol=1e-12)
    assert np.all(prof > 1.0) and np.all(np.diff(prof[: ly // 2]) < 0)


@pytest.mark.parametrize(("refine", "walls"), [(1, "boundary"), (2, "boundary"), (2, "centre")])
def test_streamline_displacement_follows_appendix_b(refine, walls):
    """The x-averaged displacement of the solver (integrated from its strain field) equals
    Appendix B's streamline formula, for single events on several rows and a random field."""
    lx, ly = 10, 8
    prop = ChannelPropagator(lx, ly, refine=refine, walls=walls)
    rng = np.random.default_rng(5)
    sources = []
    for row in (0, 2, ly - 1):
        s = np.zeros((2, ly, lx))
        s[1, row, 4] = 1.0
        s[0, row, 1] = 0.5  # xx events move no streamline
        sources.append(s)
    sources.append(rng.standard_normal((2, ly, lx)))
    for s in sources:
        u = displacement(prop, s)
        gamma = 2.0 * s[1].mean(axis=1)
        np.testing.assert_allclose(u[0].mean(axis=1), appendix_b(gamma, prop.row_area),
                                   atol=1e-14)
        assert np.abs(u[1].mean(axis=1)).max() < 1e-15


def test_displacement_is_consistent_with_the_strain():
    """Refine 1: the spectral x-derivative of u_x is the total strain eps_xx = G s + s
    (channel, lattice wall kernel: the displacement solves the lattice wall constraints, so
    it is that kernel's, whichever kernel the propagator uses), and the symmetrised gradient
    of u the total strain (periodic, odd sizes, no Nyquist ambiguity)."""
    rng = np.random.default_rng(11)
    prop = ChannelPropagator(9, 6, refine=1, wall_kernel="lattice")
    src = rng.standard_normal((2, 6, 9))
    np.testing.assert_allclose(displacement(ChannelPropagator(9, 6, refine=1), src),
                               displacement(prop, src), atol=1e-14)
    s = rng.standard_normal((2, 6, 9))
    u = displacement(prop, s)
    p = 2 * np.pi * np.fft.fftfreq(9)
    exx = np.fft.ifft(1j * p * np.fft.fft(u[0], axis=-1), axis=-1).real
    np.testing.assert_allclose(exx, prop.apply(s)[0] + s[0], atol=1e-14)
    per = PeriodicPropagator(9, 7, refine=1, mean_mode="stress")
    s = rng.standard_normal((2, 7, 9))
    s -= s.mean(axis=(1, 2), keepdims=True)
    u = np.fft.fft2(displacement(per, s))
    px = 2 * np.pi * np.fft.fftfreq(9)[None, :]
    qy = 2 * np.pi * np.fft.fftfreq(7)[:, None]
    tot = per.apply(s) + s
    np.testing.assert_allclose(np.fft.ifft2(1j * px * u[0]).real, tot[0], atol=1e-14)
    np.testing.assert_allclose(np.fft.ifft2((1j * qy * u[0] + 1j * px * u[1]) / 2).real,
                               tot[1], atol=1e-14)


def test_options_registry_and_backends():
    assert GEOMETRIES["channel"] is ChannelPropagator
    prop = build_propagator("channel", 12, 6, refine=2, walls="boundary", mean_mode="stress")
    assert isinstance(prop, ChannelPropagator) and prop.geometry == "channel"
    assert prop.wall_positions == (0.0, 6.0)
    assert ChannelPropagator(12, 6, refine=2, walls="centre").wall_positions == (0.5, 5.5)
    with pytest.raises(ValueError, match="even refine"):
        ChannelPropagator(8, 6, refine=1, walls="centre")
    with pytest.raises(ValueError, match="even refine"):
        ChannelPropagator(8, 6, refine=3, walls="centre")
    with pytest.raises(ValueError, match="walls"):
        ChannelPropagator(8, 6, walls="top")
    with pytest.raises(ValueError, match="mean_mode"):
        ChannelPropagator(8, 6, mean_mode="both")
    with pytest.raises(ValueError, match="wall_kernel"):
        ChannelPropagator(8, 6, wall_kernel="paper")
    assert ChannelPropagator(8, 6).wall_kernel == "continuum"
    # mean_mode does not change the operator: the walls fix the macroscopic strain
    src = np.random.default_rng(2).standard_normal((2, 6, 12))
    np.testing.assert_array_equal(prop.apply(src),
                                  ChannelPropagator(12, 6, refine=2).apply(src))
    if "pyfftw" in available_backends():
        for walls in ("boundary", "centre"):
            a = ChannelPropagator(12, 6, refine=2, walls=walls, fft_backend="scipy").apply(src)
            b = ChannelPropagator(12, 6, refine=2, walls=walls, fft_backend="pyfftw").apply(src)
            np.testing.assert_allclose(a, b, atol=1e-14)


def test_convolve_works_in_place_without_allocating():
    prop = ChannelPropagator(64, 32, refine=2)
    buf = prop.buffer
    buf[...] = np.random.default_rng(0).standard_normal(buf.shape)
    prop.convolve()
    tracemalloc.start()
    for _ in range(20):
        prop.convolve()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert prop.buffer is buf
    assert peak < 4096  # no arrays (one row of the spectrum alone is 1 kB)
