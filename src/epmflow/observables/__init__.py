"""What is measured during a run, beyond the macroscopic series of :mod:`epmflow.trackers`."""
