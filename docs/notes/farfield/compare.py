"""Far-field ratio lattice / continuum for single events (lx=64, ly=16, col=32)."""
import sys, numpy as np
sys.path.insert(0, "/tmp/farfield")
from ref import continuum_response
from epmflow.propagators import ChannelPropagator

LX, LY, COL = 64, 16, 32
_cache = {}
def cont(row, comp):
    key = (row, comp)
    if key not in _cache:
        _cache[key] = continuum_response(LX, LY, row, COL, comp, A=60)
    return _cache[key]

def masks(row):
    yy, xx = np.mgrid[0:LY, 0:LX]
    d = np.hypot(yy - row, xx - COL)
    return d

def ratio_stats(lat, ref, row, dmin=4.0, dmax=None, rel=0.05):
    """least-squares ratio sum(L C)/sum(C^2) over receivers at distance >= dmin (both comps),
    and min/max of pointwise L/C over receivers with |C| > rel * max|C| in that set."""
    d = masks(row)
    sel = d >= dmin
    if dmax is not None:
        sel &= d < dmax
    L, C = lat[:, sel], ref[:, sel]
    ls = (L * C).sum() / (C * C).sum()
    big = np.abs(C) > rel * np.abs(C).max()
    pr = L[big] / C[big]
    return ls, pr.min(), pr.max(), np.abs(L - C).max() / np.abs(C).max()

def lattice(row, comp, refine, prop=None):
    prop = prop or ChannelPropagator(LX, LY, refine=refine)
    return prop.response(comp, row, COL)

if __name__ == "__main__":
    for row in (0, 1, 2, 8):
        for comp in ("xx", "xy"):
            ref = cont(row, comp)
            for r in (1, 2, 4, 8):
                lat = lattice(row, comp, r)
                out = [ratio_stats(lat, ref, row, a, b) for a, b in ((4, 8), (8, 16), (16, None), (4, None))]
                print(f"row {row} {comp} refine {r}: " + "  ".join(
                    f"[{a}] ls {o[0]:.4f} pt {o[1]:.3f}..{o[2]:.3f}" for a, o in zip(("4-8", "8-16", ">=16", ">=4"), out)), flush=True)
