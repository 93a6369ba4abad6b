"""Patched copies of the wall-constraint construction (monkeypatching
epmflow.propagators.channel._wall_vectors; the numba kernels are unchanged).

The lattice wall term is G = G_img - sum_delta b b^H / e with
b = sum_{n in delta} (a_n / D_n) w_n and e = sum_{n in delta} a_n^2 / D_n;
today a_n = q_n (band-limited u_x = 0 on the wall line y = 0, Nyquist term included)."""
import numpy as np, scipy.fft
import epmflow.propagators.channel as ch

_orig = ch._wall_vectors

def make_wall_vectors(constraint):
    """constraint(q, n, n_fine, width, p) -> a_n (M, N) replacing q_n."""
    def _wv(p, n_fine, width):
        q, stiff = ch.sine_stiffness(p, n_fine, width)
        n = np.arange(1, n_fine + 1)
        a_n = np.broadcast_to(constraint(q, n, n_fine, width, p), stiff.shape)
        cu = p[:, None] * q * a_n / stiff
        cv = a_n * (p[:, None] ** 2 - q * q) / 2.0 / stiff
        ee = a_n * a_n / stiff
        us, vs, es = [], [], []
        for parity in (0, 1):
            mask = (n % 2) == parity
            a = np.zeros((p.size, n_fine))
            a[:, 1:] = np.where(mask[:-1], cu[:, :-1], 0.0) / 2.0
            us.append(scipy.fft.dct(a, type=3, axis=-1))
            b = np.where(mask, cv, 0.0)
            b[:, :-1] /= 2.0
            vs.append(scipy.fft.dst(b, type=3, axis=-1))
            es.append(np.where(mask, ee, 0.0).sum(axis=-1))
        return np.stack(us), np.stack(vs), np.stack(es)
    return _wv

BASE = lambda q, n, N, L, p: q
def NO_NYQ(q, n, N, L, p):
    a = q.copy(); a[-1] = 0.0; return a
def HALF_NYQ(q, n, N, L, p):
    a = q.copy(); a[-1] *= 0.5; return a
def SHIFT(beta):
    """no slip imposed on the band-limited u_x at y = beta * h (h = L / N; beta < 0: outside)."""
    def f(q, n, N, L, p):
        return q * np.cos(q * beta * L / N)
    return f

def build(constraint, lx, ly, refine, **kw):
    ch._wall_vectors = make_wall_vectors(constraint)
    try:
        return ch.ChannelPropagator(lx, ly, refine=refine, **kw)
    finally:
        ch._wall_vectors = _orig
