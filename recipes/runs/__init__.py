"""The run directory and the run's life: lock, files (CSVs, checkpoints), lifecycle, exit."""
