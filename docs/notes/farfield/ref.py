"""Continuum reference: block-uniform eigenstrain between clamped walls y=0, y=ly (x periodic lx),
block-averaged response. Uses the test-suite's exact ODE solution per streamwise wavenumber
(continuum_strip_operator: free-line Green function + 4 homogeneous modes), summed over the x
aliases p_m + 2 pi a with weight sinc^2 (source block spread x receiver block mean)."""
import sys, numpy as np
sys.path.insert(0, __import__("os").path.join(__import__("os").path.dirname(__import__("os").path.abspath(__file__)), "../../../tests"))
from test_propagator_channel import continuum_strip_operator

def continuum_response(lx, ly, row, col, comp, A=60, edges=None):
    """(2, ly, lx) continuum elastic strain per unit eigenstrain comp ('xx'/'xy') on block (row,col)."""
    c = 0 if comp == "xx" else 1
    if edges is None:
        edges = np.arange(ly + 1.0)
    n = len(edges) - 1
    spec = np.zeros((2, n, lx), complex)
    ms = np.fft.fftfreq(lx, 1.0 / lx).astype(int)
    for mi, m in enumerate(ms):
        if m == 0:
            # exact p = 0 (the a != 0 aliases have zero weight)
            w = np.diff(edges)
            if c == 0:
                spec[0, row, mi] = -1.0
            else:
                spec[1, :, mi] = -w[row] / edges[-1]
            continue
        a = np.arange(-A, A + 1)
        p = 2 * np.pi * m / lx + 2 * np.pi * a
        wgt = np.sinc(p / (2 * np.pi)) ** 2
        op = continuum_strip_operator(p, edges)  # (P, 2, n, 2, n)
        spec[:, :, mi] = np.einsum("a,aij->ij", wgt, op[:, :, :, c, row])
    x = np.arange(lx)
    ph = np.exp(2j * np.pi * np.outer(ms, x - col) / lx)  # (m, x)
    return (spec @ ph).real / lx

if __name__ == "__main__":
    import time
    t = time.time()
    r1 = continuum_response(64, 16, 0, 32, "xx", A=30)
    r2 = continuum_response(64, 16, 0, 32, "xx", A=80)
    print("time", time.time() - t)
    far = np.ones((16, 64), bool)
    far[:5, 28:37] = False
    print("alias convergence (far):", np.abs(r1 - r2)[:, far].max(), np.abs(r2)[:, far].max())
    print("alias convergence (all):", np.abs(r1 - r2).max())
    print("sum", r2[0].sum(), r2[1].sum())
