"""Analyses made after (or beside) a run: flow curves and fits, responses, channel profiles."""
