"""The one command line, ``rossgc``. Each subcommand lives in its own module exposing
``add_arguments(parser)`` and ``run(args) -> int``; only the chosen one is imported (by its loader
below), so that ``rossgc fly`` never pays for (or needs) torch or cvxpy."""
from __future__ import annotations

import argparse
import sys
from types import ModuleType
from typing import Callable


def _fly() -> ModuleType:
    from rossgc_mav.apps import fly
    return fly


def _serve() -> ModuleType:
    from rossgc_mav.apps import serve
    return serve


def _sitl() -> ModuleType:
    from sim import sitl_cli
    return sitl_cli


def _certify() -> ModuleType:
    from certify import cli_certify
    return cli_certify


def _check() -> ModuleType:
    from certify import cli_check
    return cli_check


def _lipschitz() -> ModuleType:
    from certify import cli_lipschitz
    return cli_lipschitz


def _train() -> ModuleType:
    from rossgc_mav.apps import train
    return train


def _sweep() -> ModuleType:
    from rossgc_mav.apps import sweep
    return sweep


def _report() -> ModuleType:
    from rossgc_mav.apps import report
    return report


# name: (loader of the subcommand's module, one-line help)
SUBCOMMANDS: dict[str, tuple[Callable[[], ModuleType], str]] = {
    "fly": (_fly, "built-in SITL + service on loopback: fly the step and S-trajectory, print a table"),
    "serve": (_serve, "run the flight-control service against a simulator link"),
    "sitl": (_sitl, "run the built-in SITL plant (PX4 simulator protocol)"),
    "certify": (_certify, "search (L*, S*) and write a checked certificate"),
    "check": (_check, "independently check a certificate file"),
    "lipschitz": (_lipschitz, "Lipschitz estimates of a policy file"),
    "train": (_train, "train the NN policy with PPO and export a scaled .npz"),
    "sweep": (_sweep, "certify x train x fly over candidate gains, L shares and seeds, on Ray"),
    "report": (_report, "plots (PNG) from a flight log (.mcap)"),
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
    load, help_text = SUBCOMMANDS[name]
    module = load()
    parser = argparse.ArgumentParser(prog=f"rossgc {name}", description=help_text)
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
