import sys, numpy as np
sys.path.insert(0, "/tmp/farfield")
from compare import cont, ratio_stats, LX, LY, COL
from variants import build, BASE, NO_NYQ, HALF_NYQ, SHIFT
V = {} if len(sys.argv) > 1 else {"base": BASE, "noNyq": NO_NYQ, "halfNyq": HALF_NYQ}
for b in [float(x) for x in sys.argv[1:]]:
    V[f"shift{b:+.3f}"] = SHIFT(b)
for name, f in V.items():
    for r in (1, 2, 4, 8):
        prop = build(f, LX, LY, r)
        line = []
        for row, comp in ((0, "xx"), (0, "xy"), (8, "xx"), (8, "xy")):
            lat = prop.response(comp, row, COL)
            ref = cont(row, comp)
            a = ratio_stats(lat, ref, row, 4, 8)[0]; b = ratio_stats(lat, ref, row, 16, None)[0]
            line.append(f"r{row}{comp} {a:.4f}/{b:.4f}")
        print(f"{name:10s} refine {r}: " + "  ".join(line), flush=True)
