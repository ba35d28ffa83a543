"""Small helpers every `cbc <command>` entry point uses: argparse set-up and error reporting."""

from __future__ import annotations

import argparse
import sys
from typing import Callable

from .errors import CbcError
from .params import GRAPH_RULES


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Show defaults (when there is one) and keep the description's line breaks."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False:
            return action.help
        return super()._get_help_string(action)


def parser(prog: str, description: str) -> argparse.ArgumentParser:
    return argparse.ArgumentParser(prog=prog, description=description, formatter_class=HelpFormatter)


def subparsers(p: argparse.ArgumentParser):
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    return sub


def add_command(sub, name: str, func: Callable, help_text: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help_text, description=help_text, formatter_class=HelpFormatter)
    p.set_defaults(func=func)
    return p


def run(p: argparse.ArgumentParser, argv: list | None) -> int:
    """Parse, run `args.func(args)`; a CbcError becomes one line on stderr and exit code 2."""
    args = p.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CbcError as exc:
        sys.stderr.write(f"{p.prog}: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"{p.prog}: interrupted\n")
        return 130


def command_line(program: str) -> str:
    """How this process was invoked, as `program sub --flag ...` (recorded in model metadata)."""
    import shlex
    import sys
    return " ".join([program] + [shlex.quote(a) for a in sys.argv[2:]])


def rule_list(text: str) -> tuple:
    """--rules: comma-separated graph rules of the flocking scenario."""
    rules = tuple(r.strip() for r in text.split(",") if r.strip())
    bad = [r for r in rules if r not in GRAPH_RULES]
    if bad or not rules:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated graph rules out of "
                                         f"{', '.join(GRAPH_RULES)}, e.g. range or range,knn")
    return rules


def delay_list(text: str) -> list:
    """--camera-delays-ms: comma-separated numbers."""
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated numbers of ms, e.g. 25,16.7,8.3,0") \
            from None
