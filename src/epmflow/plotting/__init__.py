"""Plots: functions ``(ds, ax=None) -> Axes`` for every analysis (matplotlib)."""
