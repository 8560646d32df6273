"""Where a run's test episodes start: the same seeds for every app and env family."""

from __future__ import annotations

# the test episodes' seeds lie this far from the training seed, so that no test episode starts
# where a training episode of the same run did
TEST_SEED_OFFSET = 1_000_003


def first_test_seed(seed: int) -> int:
    """The first test seed of a run trained with ``seed``: sub-env ``i`` gets ``+ i``."""
    return int(seed) + TEST_SEED_OFFSET
