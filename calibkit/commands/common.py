"""What every command shares: stderr lines, JSON on stdout, the command line as provenance."""

import shlex
import sys


def eprint(*a):
    print(*a, file=sys.stderr, flush=True)


def print_json(doc):
    """One JSON object on stdout; NaN and infinity as null (JSON has neither)."""
    from ..jsonable import dumps
    print(dumps(doc), flush=True)


def command_line() -> str:
    """The command as the user typed it, for provenance."""
    return shlex.join(["calibkit", *sys.argv[1:]])


def board_args(a):
    """(cols, rows) or None, and the square in metres or None, from --board/--square."""
    from ..boards import parse_board_size
    return (parse_board_size(a.board) if a.board else None), a.square
