"""tests/agree.py: what counts as the same run across processes and thread pools."""

import pytest

from .agree import DELTA_M, assert_agree


def _doc(x_m=1.25, status="ok", nis=2.9, cov=1.9e-6):
    return {"photos": [{"status": status, "associations": [[0, 1]], "nis": nis,
                        "corners": [{"xy_m": [x_m, -2.5], "cov_m2": [[cov, 1e-8], [1e-8, cov]]}]}],
            "confidence": 0.681}


def test_rounding_sized_differences_agree():
    want = _doc()
    # the largest differences measured between the command line (one BLAS thread) and a
    # two-thread process on the rendered SLAM sequence: 1.4e-9 m, NIS 1.3e-6, cov 3e-13 m^2
    assert_agree(_doc(x_m=1.25 + 1.4e-9, nis=2.9 + 1.3e-6, cov=1.9e-6 + 3e-13), want)
    assert_agree({"confidence": 0.682}, {"confidence": 0.681})  # rounded to 3 decimals: one unit


@pytest.mark.parametrize("got", [
    _doc(x_m=1.25 + 100 * DELTA_M),      # a corner 10 um away: not rounding
    _doc(status="rejected"),             # another decision
    _doc(nis=2.95),
    _doc(cov=1.9e-6 * 1.01),
    {"photos": [], "confidence": 0.681},  # a photo lost
], ids=["moved", "status", "nis", "cov", "lost"])
def test_real_differences_do_not(got):
    with pytest.raises(AssertionError):
        assert_agree(got, _doc())
