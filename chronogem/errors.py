"""How the command-line tools (``chronogem``, ``c3po``) report a bad input: one line on stderr, ``error: ...``,
exit status 2, no traceback.

A command checks its inputs (options, files, configs) before it builds or compiles anything and calls
``inputs_checked(args)`` once they have passed. ``run`` turns an input error raised before that point
(``INPUT_ERRORS``: a config's ConfigError and any other ValueError, a missing or clashing file, a bad option
value) into that line; after it, an error is a fault of the run and keeps its traceback. ``--debug`` (every
parser built with ``Parser`` has it, on every subcommand) or the environment variable ``CHRONOGEM_DEBUG=1``
shows the traceback of an input error too. Usage errors that argparse finds (an unknown option, a value
of the wrong type) are one line as well (``Parser.error``).
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Callable

DEBUG_VARIABLE = "CHRONOGEM_DEBUG"

INPUT_ERRORS: tuple[type[BaseException], ...] = (
    ValueError,  # chronogem.validate.ConfigError, unknown names, bad files (chronogem.dataset, chronogem.files)
    FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError,
    argparse.ArgumentTypeError,  # a NAME=VALUE list parsed inside a command
)

_CHECKED = "_chronogem_inputs_checked"  # the flag ``inputs_checked`` sets on the parsed arguments


class Parser(argparse.ArgumentParser):
    """An ArgumentParser with ``--debug`` on it and on each of its subcommands (argparse builds them with
    the parent's class), whose usage errors are one ``error:`` line and exit status 2."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                          help=f"show the traceback of an input error (or set {DEBUG_VARIABLE}=1)")

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"error: {one_line(message)} (see {self.prog} --help)\n")

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        # argparse takes "--eval-eps -1,abc" for an option followed by another option ("-1,abc") and answers
        # "expected one argument"; joined as "--eval-eps=-1,abc", the value reaches the option's own check,
        # whose message says what is wrong with it.
        return super().parse_known_args(_join_dash_values(self, sys.argv[1:] if args is None else list(args)),
                                        namespace)


def _join_dash_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``argv`` with every option that takes one value joined to a following value that starts with "-" but
    is no option of ``parser`` or of its subcommands ("--eval-eps", "-1,abc" -> "--eval-eps=-1,abc")."""
    takes_value, known = set(), set()
    parsers = [parser]
    while parsers:
        p = parsers.pop()
        for action in p._actions:
            known.update(action.option_strings)
            if action.option_strings and action.nargs is None and action.const is None and \
                    not isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
                takes_value.update(action.option_strings)
            if isinstance(action, argparse._SubParsersAction):
                parsers.extend(action.choices.values())
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] in takes_value and i + 1 < len(argv) and argv[i + 1].startswith("-") and argv[i + 1] not in known \
                and argv[i + 1] != "--":
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def one_line(message: object) -> str:
    """``message`` with its line breaks and runs of spaces folded into single spaces."""
    return " ".join(str(message).split())


def debugging(args: argparse.Namespace | None = None) -> bool:
    """Whether input errors show their traceback: ``--debug`` given, or CHRONOGEM_DEBUG set to anything
    but "", 0, false, no or off."""
    if args is not None and getattr(args, "debug", False):
        return True
    return os.environ.get(DEBUG_VARIABLE, "").strip().lower() not in ("", "0", "false", "no", "off")


def inputs_checked(args: argparse.Namespace) -> None:
    """Mark the command's inputs as checked: from here on it works, and an error is not an input error."""
    setattr(args, _CHECKED, True)


def run(command: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """``command(args)``'s exit status; an input error raised before ``inputs_checked(args)`` is printed as
    one ``error:`` line and gives 2 (unless ``debugging``: then it propagates with its traceback)."""
    setattr(args, _CHECKED, False)
    try:
        return command(args)
    except INPUT_ERRORS as err:
        if getattr(args, _CHECKED, False) or debugging(args):
            raise
        print(f"error: {one_line(err) or type(err).__name__}", file=sys.stderr)
        return 2
