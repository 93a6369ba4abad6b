import sys, numpy as np
sys.path.insert(0, "/tmp/farfield"); sys.path.insert(0, "/work/main/tests")
from variants2 import build
from test_propagator_channel import full_matrix
from compare import cont, ratio_stats, LX, LY, COL
for lx, ly, r in ((8, 6, 2), (8, 6, 1)):
    prop = build(lx, ly, r, "inf", "avgband")
    g = full_matrix(prop); ev = np.linalg.eigvalsh((g + g.T) / 2)
    print(f"{lx}x{ly} r{r}: asym {np.abs(g-g.T).max():.1e} eig [{ev.min():.6f}, {ev.max():.2e}] sum {prop.response('xy',0,3)[1].sum():.12f}")
for r in (1, 2, 4, 8):
    prop = build(LX, LY, r, "inf", "avgband")
    out = []
    for row, comp in ((0, "xx"), (0, "xy"), (8, "xx"), (8, "xy")):
        lat = prop.response(comp, row, COL); ref = cont(row, comp)
        out.append(f"r{row}{comp} {ratio_stats(lat, ref, row, 4, 8)[0]:.4f}/{ratio_stats(lat, ref, row, 16, None)[0]:.4f}")
    print(f"e=inf b=avgband refine {r}:", " ".join(out), flush=True)
