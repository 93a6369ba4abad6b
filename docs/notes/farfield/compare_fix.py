"""Far-field ratio lattice / continuum (least squares per distance band, as compare.py) for the
wall kernels 'lattice' (epmflow <= this fix) and 'continuum' (the default now): wall-row and
next-to-wall events, xx and xy, boundary walls (lx 64, ly 16) and centre walls (lx 64, ly 17,
the same width L = 16), refine 1 / 2 / 4 / 8. Also the largest pointwise error at >= 4 blocks
relative to the largest continuum value there.
Run: PYTHONPATH=../../../src python compare_fix.py > compare_fix.txt"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ref import continuum_response  # noqa: E402

from epmflow.propagators import ChannelPropagator  # noqa: E402

LX, COL = 64, 32
BANDS = ((4, 8), (8, 16), (16, None), (4, None))


def stats(lat, ref, row, dmin, dmax):
    ly = lat.shape[1]
    yy, xx = np.mgrid[0:ly, 0:LX]
    d = np.hypot(yy - row, xx - COL)
    sel = d >= dmin
    if dmax is not None:
        sel &= d < dmax
    L, C = lat[:, sel], ref[:, sel]
    return (L * C).sum() / (C * C).sum(), np.abs(L - C).max() / np.abs(C).max()


if __name__ == "__main__":
    for walls, ly in (("boundary", 16), ("centre", 17)):
        edges = (np.arange(ly + 1.0) if walls == "boundary"
                 else np.concatenate([[0.0], np.arange(0.5, ly - 1.0), [ly - 1.0]]))
        for row in (0, 1):
            for comp in ("xx", "xy"):
                ref = continuum_response(LX, ly, row, COL, comp, A=60, edges=edges)
                for r in ((1, 2, 4, 8) if walls == "boundary" else (2, 4, 8)):
                    for kernel in ("lattice", "continuum"):
                        prop = ChannelPropagator(LX, ly, refine=r, walls=walls,
                                                 wall_kernel=kernel)
                        lat = prop.response(comp, row, COL)
                        out = [stats(lat, ref, row, a, b) for a, b in BANDS]
                        print(f"{walls} row {row} {comp} refine {r} {kernel:9s}: " + "  ".join(
                            f"[{a}-{b or ''}] {o[0]:.4f}" for (a, b), o in zip(BANDS, out))
                            + f"  max|err|/max|ref| (>=4) {out[-1][1]:.4f}", flush=True)
