"""The one board grammar: '[KIND:]COLSxROWS' in the kind's own units and a length with its unit,
for every command's --board/--square and for the API's one `board` parameter; the older
spellings still read the same."""

import json
import shutil
import warnings
from pathlib import Path

import pytest

from calibkit.boards import Board, make_board
from calibkit.cli import main
from calibkit.errors import CalibkitError
from calibkit.session_folder import read_session

BUNDLED = Path(__file__).resolve().parents[1] / "sessions" / "synth-fisheye"


@pytest.fixture
def one_view(tmp_path):
    """The bundled session's first view alone, with its session.toml (a 9x6 board of 40 mm)."""
    s = tmp_path / "s"
    (s / "images").mkdir(parents=True)
    shutil.copy(BUNDLED / "images" / "view_00.png", s / "images")
    shutil.copy(BUNDLED / "session.toml", s)
    return s


def test_read_session_takes_one_board_parameter(one_view):
    toml = read_session(one_view).board
    assert toml == Board(9, 6, 0.04)
    assert read_session(one_view, "8x6").board == read_session(one_view, (8, 6)).board == Board(8, 6, 0.04)
    assert read_session(one_view, "checkerboard:8x6", 0.03).board == Board(8, 6, 0.03)
    given = make_board("charuco", (10, 7), 0.04, 0.03)
    assert read_session(one_view, given).board == given  # a Board is used as it is
    with pytest.warns(DeprecationWarning, match="board="):
        assert read_session(one_view, board_size=(8, 6)).board == Board(8, 6, 0.04)
    with pytest.raises(CalibkitError, match="checkerboard board, not a charuco one"):
        read_session(one_view, "charuco:10x7")  # its markers are not in a size


def test_a_kind_in_board_makes_the_board_without_a_table(one_view):
    (one_view / "session.toml").unlink()
    assert read_session(one_view, "8x6", 0.03).board == Board(8, 6, 0.03)
    with pytest.raises(CalibkitError, match="marker_m"):  # a ChArUco board needs its markers' size
        read_session(one_view, "charuco:10x7", 0.04)


def _detect_json(capsys, *args):
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            code = main(["detect", *map(str, args), "--json", "--no-cache"])
        except SystemExit as e:  # argparse's refusal of a flag's value, one line (cli._Parser)
            code = e.code
    out, err = capsys.readouterr()
    return code, (json.loads(out) if out.strip() else None), err


@pytest.mark.parametrize("board, square", [("9x6", "40mm"), ("checkerboard:9x6", "4cm"), ("9x6", "0.04")])
def test_detect_takes_the_grammar_pattern_takes(one_view, capsys, board, square):
    code, doc, _ = _detect_json(capsys, one_view, "--board", board, "--square", square)
    assert code == 0 and doc["board"] == "9x6@0.04m" and doc["images_found"] == 1


@pytest.mark.parametrize("args, words", [
    (("--square", "40xx"), "--square: length '40xx' is not a number with a unit"),
    (("--square", "40"), "did you mean 40mm"),
    (("--board", "charuco:10x7"), "checkerboard board, not a charuco one"),
    (("--board", "hexagon:9x6"), "not one of checkerboard, charuco, aprilgrid"),
])
def test_detect_refuses_a_board_it_cannot_read(one_view, capsys, args, words):
    code, doc, err = _detect_json(capsys, one_view, *args)
    lines = err.strip().splitlines()
    assert code == 2 and doc is None and len(lines) == 1 and words in lines[0], err


def test_synth_takes_the_kind_in_board(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["synth", "session", str(out), "--board", "charuco:6x5", "--square", "50mm", "--marker", "35mm",
                 "--views", "3"]) == 0
    capsys.readouterr()
    assert read_session(out).board == make_board("charuco", (6, 5), 0.05, 0.035)


@pytest.mark.parametrize("text, board, metres", [("2.6", False, 2.6), ("260cm", False, 2.6), ("2600mm", False, 2.6),
                                                  ("0", False, 0.0), ("-1", False, -1.0), ("22cm", True, 0.22)])
def test_a_length_of_any_flag(text, board, metres):
    from calibkit.boards import parse_length
    assert parse_length(text, board=board) == pytest.approx(metres, rel=1e-15)


@pytest.mark.parametrize("text", ["2.6", "-1", "0"])
def test_a_board_length_is_positive_and_not_a_millimetre_figure(text):
    from calibkit.boards import parse_length
    with pytest.raises(CalibkitError):
        parse_length(text)
