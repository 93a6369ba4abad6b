"""Invariants of the proposed fix (e = continuum series, b = subrow-averaged continuum
wall-force strain) on small lattices, and tail-length (M) convergence of the ratios."""
import sys, numpy as np
sys.path.insert(0, "/tmp/farfield"); sys.path.insert(0, "/work/main/tests")
from variants2 import build
from test_propagator_channel import full_matrix
from compare import cont, ratio_stats, LX, LY, COL
for lx, ly, r in ((8, 6, 2), (8, 5, 2), (8, 6, 1), (8, 4, 3)):
    for mode in (("lat", "lat"), ("inf", "cont")):
        prop = build(lx, ly, r, *mode)
        g = full_matrix(prop)
        ev = np.linalg.eigvalsh((g + g.T) / 2)
        resp = prop.response("xy", 0, 3); rxx = prop.response("xx", 0, 3)
        print(f"{lx}x{ly} r{r} {mode}: asym {np.abs(g-g.T).max():.1e} eig [{ev.min():.6f}, {ev.max():.2e}]"
              f" sum_xy {resp[1].sum():.12f} sum_xx {rxx[0].sum():.12f}"
              f" rowmean spread {np.ptp(resp[1].mean(1)):.1e}", flush=True)
for M in (16, 32, 64):
    prop = build(LX, LY, 2, "inf", "cont", M)
    out = []
    for row, comp in ((0, "xx"), (0, "xy")):
        lat = prop.response(comp, row, COL); ref = cont(row, comp)
        out.append(f"r{row}{comp} {ratio_stats(lat, ref, row, 4, 8)[0]:.4f}/{ratio_stats(lat, ref, row, 16, None)[0]:.4f}")
    print("M", M, " ".join(out), flush=True)
