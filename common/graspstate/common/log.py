"""The one configured logger of graspstate: services and commands log through ``get_logger``."""

from __future__ import annotations

import logging
import sys

_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def setup_logging(verbosity: int = 0) -> None:
    """Configure the ``graspstate`` logger once (stderr; INFO, or DEBUG with ``-v``)."""
    root = logging.getLogger("graspstate")
    if not root.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter(_FORMAT))
        root.addHandler(handler)
    root.setLevel(logging.DEBUG if verbosity > 0 else logging.INFO)


def get_logger(name: str) -> logging.Logger:
    """A child of the ``graspstate`` logger, e.g. ``get_logger("fusion")``."""
    return logging.getLogger(f"graspstate.{name}")
