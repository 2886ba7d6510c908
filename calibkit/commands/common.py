"""What every command shares: stderr lines, JSON on stdout, the command line as provenance."""

import shlex
import sys


def eprint(*a):
    print(*a, file=sys.stderr, flush=True)


def print_json(doc):
    """One JSON object on stdout; NaN and infinity as null (JSON has neither)."""
    from ..jsonable import dumps
    print(dumps(doc), flush=True)


_ARGV = None  # the arguments cli.main was given; None: this process's command line


def set_argv(argv):
    global _ARGV
    _ARGV = None if argv is None else list(argv)


def command_line() -> str:
    """The command as the user typed it (or as cli.main was called), for provenance."""
    return shlex.join(["calibkit", *(sys.argv[1:] if _ARGV is None else _ARGV)])


def board_args(a):
    """(cols, rows) or None, and the square in metres or None, from --board/--square."""
    from ..boards import parse_board_size
    return (parse_board_size(a.board) if a.board else None), a.square
