"""Use of a trained policy: test episodes, trained runs, videos, export, the trainer's hooks."""
