"""Draw coverage.png and metrics.png of a live run folder (as `simulate` draws them)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR")


def run(args: argparse.Namespace) -> int:
    from groundstation.live.figures import plot_run

    for path in plot_run(args.run_dir):
        print(path)
    return 0
