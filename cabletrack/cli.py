"""``cabletrack COMMAND ...``: the one command line. Each command's module loads only when it runs,
so ``serve`` never imports the benchmarks or load tools."""

from __future__ import annotations

import argparse
import importlib
import sys

#: Each command: (module, its main function, one line for the overview). Every main takes
#: the command's own arguments and returns an exit status.
COMMANDS = {
    "serve": ("cabletrack.app.cli", "main", "run the live service (web page, REST, Rerun, viser)"),
    "detect": ("cabletrack.detector.__main__", "detect_main", "detect the line in image files"),
    "evaluate": ("cabletrack.detector.evaluate", "main",
                 "accuracy on generated scenes, the bundled clips and real frames"),
    "bench": ("cabletrack.detector.bench", "main", "detector speed against the OpenCV baseline"),
    "make-videos": ("cabletrack.detector.__main__", "make_videos_main",
                    "render the sample clips with their ground truth"),
    "sim": ("cabletrack.sim.run", "main",
            "closed-loop cable following: a simulated vehicle driven through the live service by MAVLink"),
    "review": ("cabletrack.review.run", "main",
               "batch reports of recorded videos: Parquet, Rerun recordings and report.html, locally or on Ray"),
    "bench-live": ("cabletrack.devtools.bench_live", "main",
                   "the live service's frame rate and latency with every sink busy"),
    "bench-review": ("cabletrack.devtools.bench_review", "main",
                     "cabletrack review's throughput on the bundled clips: 1 worker, N workers, Ray"),
    "stress": ("cabletrack.devtools.stress", "main", "load and slow clients on the live service"),
}


def dispatch(commands: dict[str, tuple[str, str, str]], argv: list[str] | None, prog: str) -> int:
    """Run ``argv[0]``'s main with the rest of ``argv``; otherwise print the overview or an error."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in commands:
        module, function, _ = commands[argv[0]]
        return getattr(importlib.import_module(module), function)(argv[1:])
    parser = argparse.ArgumentParser(prog=prog, description="cabletrack: cable following for "
                                     "underwater vehicles, and its live visual-debugging app.",
                                     epilog=f"'{prog} COMMAND --help' explains each command's options.")
    subcommands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (_, _, text) in commands.items():
        subcommands.add_parser(name, help=text)
    parser.parse_args(argv)  # no command, or an unknown one: argparse prints why and exits 2
    return 2


def main(argv: list[str] | None = None) -> int:
    return dispatch(COMMANDS, argv, prog="cabletrack")
