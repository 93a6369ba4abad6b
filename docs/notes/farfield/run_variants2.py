import sys, numpy as np
sys.path.insert(0, "/tmp/farfield")
from compare import cont, ratio_stats, LX, LY, COL
from variants2 import build
combos = [tuple(a.split(":")) for a in sys.argv[1:]]
refines = (1, 2, 4, 8)
for e_mode, b_mode in combos:
    for r in refines:
        prop = build(LX, LY, r, e_mode, b_mode)
        line = []
        for row, comp in ((0, "xx"), (0, "xy"), (8, "xx"), (8, "xy")):
            lat = prop.response(comp, row, COL)
            ref = cont(row, comp)
            a = ratio_stats(lat, ref, row, 4, 8)[0]; b = ratio_stats(lat, ref, row, 16, None)[0]
            line.append(f"r{row}{comp} {a:.4f}/{b:.4f}")
        print(f"e={e_mode} b={b_mode} refine {r}: " + "  ".join(line), flush=True)
