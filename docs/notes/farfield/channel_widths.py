"""Channel flow with the two wall kernels side by side at sigma_w 0.48, widths 6, 10, 16, 24
(width 12: channel_runs.py); same runs as channel_runs.py otherwise.
Run: PYTHONPATH=../../../src python channel_widths.py > channel_widths.txt"""
from channel_runs import table

if __name__ == "__main__":
    table([(w, 0.48) for w in (6, 10, 16, 24)])
