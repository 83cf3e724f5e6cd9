"""`ftsm-crane`: the command-line tool. Each subcommand lives in its own `cmd_*.py` module.

A subcommand module defines `register(subparsers)`, which adds its parser and sets `func`
to a callable taking the parsed arguments and returning an exit code. The packages' own errors
(ControlError and its subclasses SimError, BridgeError: bad parameters, files, values) become
one line on stderr and exit code 2; any other exception is a bug and stays a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from ftsm_crane_control.errors import ControlError

__all__ = ["main", "SUBCOMMANDS"]

SUBCOMMANDS = (
    "ftsm_crane_sim.tools.cmd_simulate",
    "ftsm_crane_sim.tools.cmd_reproduce",
    "ftsm_crane_sim.tools.cmd_demo",
    "ftsm_crane_sim.tools.cmd_analyze",
    "ftsm_crane_sim.tools.cmd_tune",
    "ftsm_crane_sim.tools.cmd_compare",
    "ftsm_crane_sim.tools.cmd_results",
    "ftsm_crane_sim.tools.cmd_calibrate",
    "ftsm_crane_sim.tools.cmd_animate",
    "ftsm_crane_sim.tools.cmd_identify",
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ftsm-crane", description="Gantry crane FTSM/TSM/SMC: simulate, analyse, tune.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
    except ControlError as exc:
        print(f"ftsm-crane {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
