"""Config checks before any work, one line per refusal: the shared toolkit and one module per app."""
