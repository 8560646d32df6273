"""Builders of a run: environments (gymnasium vector envs, VMAS), models, collector, loss, update."""
