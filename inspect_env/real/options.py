"""Options the real-arm commands share (``inspect-env bridge`` and ``inspect-env replay``);
light to import (the bridge's watching parent imports no loop module)."""

from __future__ import annotations

import argparse

ESTIMATORS = ("raw", "fused")  # per-frame estimates, or the base-frame fused estimate


def add_estimator_option(parser: argparse.ArgumentParser) -> None:
    """``--estimator raw|fused`` (the bridge's and the replay's)."""
    parser.add_argument(
        "--estimator",
        choices=ESTIMATORS,
        default="raw",
        help="per-frame normal estimates (default) or the base-frame fused estimate",
    )
