"""What the project's commands (evaluation, analysis, benchmarks) share on their command
line: an argparse parser whose errors are one line (``error: MESSAGE (see --help)`` on stderr,
exit status 2, before any work starts), argument types for counts, seeds and devices, and
:func:`refuse` for bad input found after parsing (the same line, the same status)."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn


def refuse(message: str) -> NoReturn:
    """``error: message`` on stderr, exit status 2."""
    print(message if message.startswith("error") else f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` with its errors in one line instead of the usage and the
    error (``--help`` still prints the usage)."""

    def error(self, message: str) -> NoReturn:  # argparse's hook for every parse error
        refuse(f"error: {message} (see --help)")


def integer(minimum: int, what: str):
    """An argparse type: an integer of at least ``minimum`` (else ``what`` it must be)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
        return value

    return parse


count = integer(1, "a positive integer")
seed = integer(0, "a seed (gymnasium and NumPy take integers >= 0)")


def device(text: str) -> str:
    """An argparse type: ``auto``, ``cpu`` or a CUDA device this machine has (what the
    recipes' ``device`` key takes)."""
    from omegaconf import OmegaConf

    from recipes.checks.toolkit import ConfigError
    from recipes.checks.toolkit import device as device_key

    try:
        return device_key(OmegaConf.create({"device": text}), "device")
    except ConfigError as err:
        raise argparse.ArgumentTypeError(f"{text!r}: {err.allowed}") from None
