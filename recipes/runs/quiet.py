"""Known-harmless library messages, filtered narrowly (by message and category) so that the
first screen of a run is the project's own lines. Nothing else is filtered."""

from __future__ import annotations

import logging
import warnings


class _DropMessage(logging.Filter):
    def __init__(self, prefix: str) -> None:
        super().__init__()
        self.prefix = prefix

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith(self.prefix)


def silence_known_noise() -> None:
    """Filters, for this process:

    - tensordict's read of ``torch._dynamo.config.inline_inbuilt_nn_modules`` under
      ``torch.compile`` (a FutureWarning about a torch setting that "does not do anything");
    - torch.compile's note that the ``record_function`` profiler ranges inside TorchRL's
      modules are not traced (they only label profiles).
    """
    warnings.filterwarnings(
        "ignore",
        message=r"torch\._dynamo\.config\.inline_inbuilt_nn_modules is deprecated",
        category=FutureWarning,
    )
    logging.getLogger("torch._dynamo.variables.ctx_manager").addFilter(
        _DropMessage("Profiler record function")
    )
