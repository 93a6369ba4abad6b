"""Variants of the wall term with continuum (infinite-series) ingredients.

e_mode: 'lat'  e = sum_{n<=N, n in delta} q_n^2 / D_n           (today)
        'inf'  e + sum_{n>N} q_n^2 / D_n^inf (D^inf = k^4/4 * N/2), tail summed to M*N + analytic rest
b_mode: 'lat'  b = sum_{n<=N} (q_n/D_n) w_n at the subrow centres   (today)
        'tail' lattice modes n<=N + the tail n = N+1..M*N of the continuum series, each mode
               averaged over the subrow (factor sin(q h/2)/(q h/2)), summed per block later
        'cont' all modes n = 1..M*N subrow-averaged (continuum wall-force field, block integrals)
The same b is used on the source and on the receiver side, so G stays exactly symmetric."""
import numpy as np, scipy.fft
import epmflow.propagators.channel as ch
_orig = ch._wall_vectors

def make(e_mode="lat", b_mode="lat", M=32):
    def _wv(p, n_fine, width):
        if b_mode == "avgband":
            import variants as _v
            hh = width / n_fine
            u0, v0, e0 = _v.make_wall_vectors(lambda q, n, N, L, pp: q * np.sinc(q * hh / 2 / np.pi))(p, n_fine, width)
            if e_mode == "inf":
                e0 = _orig(p, n_fine, width)[2]  # lattice e, the tail is added below
        else:
            u0, v0, e0 = _orig(p, n_fine, width)
        if e_mode == "lat" and b_mode == "lat":
            return u0, v0, e0
        N, L = n_fine, width
        h = L / N
        nn = np.arange(1, M * N + 1)
        q = np.pi * nn / L
        k4 = (p[:, None] ** 2 + q * q) ** 2
        Dinf = k4 / 4 * (N / 2.0)
        y = (np.arange(N) + 0.5) * h
        u, v, e = u0.copy(), v0.copy(), e0.copy()
        for par in (0, 1):
            mask = (nn % 2) == par
            if e_mode == "inf":
                tail = mask & (nn > N)
                et = np.where(tail, q * q / Dinf, 0).sum(-1)
                # rest beyond M*N: q^2/D ~ 8/(N q^2), every other n
                qmax = q[-1]
                et += 8.0 / N * (L / np.pi) ** 2 / (2.0 * M * N) / 1.0 * 0.5 * 2  # ~ sum_{n>MN, parity} 8 L^2/(N pi^2 n^2)
                e[par] = e0[par] + et
            if b_mode == "avgband":  # lattice modes only, constraint weights q_n sinc(q_n h/2)
                pass
            if b_mode in ("tail", "cont"):
                sel = mask & (nn > N) if b_mode == "tail" else mask
                avg = np.sinc(q * h / 2 / np.pi)  # subrow average of cos/sin(q y)
                cu = np.where(sel, p[:, None] * q * q / Dinf * avg, 0.0)
                cv = np.where(sel, q * (p[:, None] ** 2 - q * q) / 2.0 / Dinf * avg, 0.0)
                if b_mode == "cont":  # n <= N with the lattice's own stiffness for the Nyquist
                    pass
                U = cu @ np.cos(np.outer(q, y))
                V = cv @ np.sin(np.outer(q, y))
                if b_mode == "tail":
                    u[par] = u0[par] + U; v[par] = v0[par] + V
                else:
                    u[par] = U; v[par] = V
        return u, v, e
    return _wv

def build(lx, ly, refine, e_mode="lat", b_mode="lat", M=32):
    ch._wall_vectors = make(e_mode, b_mode, M)
    try:
        return ch.ChannelPropagator(lx, ly, refine=refine)
    finally:
        ch._wall_vectors = _orig
