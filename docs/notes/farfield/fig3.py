"""The wall self-response table (paper Fig. 3, docs/walls.md section 10) for both wall kernels.
Run: PYTHONPATH=../../../src python fig3.py > fig3.txt"""
import numpy as np

from epmflow.analysis.response import wall_self_response_profile

if __name__ == "__main__":
    for kernel in ("continuum", "lattice"):
        for r in (1, 2, 4, 8):
            ds = wall_self_response_profile(lx=64, ly=32, refine=r, wall_kernel=kernel)
            rat = ds["ratio"].values
            print(f"boundary xy {kernel:9s} refine {r} (bulk {ds.attrs['bulk']:.5f}): "
                  + " ".join(f"{v:.4f}" for v in np.r_[rat[:6], rat[15]]), flush=True)
        for r in (2, 4):
            ds = wall_self_response_profile(lx=64, ly=33, refine=r, walls="centre",
                                            wall_kernel=kernel)
            print(f"centre xy {kernel:9s} refine {r}: "
                  + " ".join(f"{v:.4f}" for v in ds["ratio"].values[:6]), flush=True)
        for r in (1, 2):
            ds = wall_self_response_profile(lx=64, ly=32, refine=r, component="xx",
                                            wall_kernel=kernel)
            print(f"boundary xx {kernel:9s} refine {r}: "
                  + " ".join(f"{v:.4f}" for v in ds["ratio"].values[:3]), flush=True)
