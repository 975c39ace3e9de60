"""The one command line, ``rossgc``. Each subcommand lives in its own module exposing
``add_arguments(parser)`` and ``run(args) -> int``; only the chosen one is imported, so that
``rossgc fly`` never pays for (or needs) torch or cvxpy."""
from __future__ import annotations

import argparse
import importlib
import sys

# name: (module, one-line help)
SUBCOMMANDS = {
    "fly": ("rossgc_mav.apps.fly", "built-in SITL + service on loopback: fly the step and S-trajectory, print a table"),
    "serve": ("rossgc_mav.apps.serve", "run the flight-control service against a simulator link"),
    "sitl": ("sim.sitl_cli", "run the built-in SITL plant (PX4 simulator protocol)"),
    "certify": ("certify.cli_certify", "search (L*, S*) and write a checked certificate"),
    "check": ("certify.cli_check", "independently check a certificate file"),
    "lipschitz": ("certify.cli_lipschitz", "Lipschitz estimates of a policy file"),
    "train": ("rossgc_mav.apps.train", "train the NN policy with PPO and export a scaled .npz"),
    "report": ("rossgc_mav.apps.report", "plots (PNG) from a flight log (.mcap)"),
}


def _top_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rossgc", description="ROSS-GC certified neural flight control over MAVLink")
    p.add_argument("command", choices=sorted(SUBCOMMANDS), metavar="COMMAND",
                   help="; ".join(f"{k}: {v[1]}" for k, v in SUBCOMMANDS.items()))
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in SUBCOMMANDS:
        _top_parser().parse_args(argv[:1] or ["--help"])
        return 2
    name, rest = argv[0], argv[1:]
    module = importlib.import_module(SUBCOMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=f"rossgc {name}", description=SUBCOMMANDS[name][1])
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
