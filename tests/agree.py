"""Two runs that differ only in rounding agree: the same structure and the same non-float
leaves (statuses, counts, ids, associations and their order), every float within a
tolerance derived from where rounding enters. Used where the two sides are computed in
different processes or thread pools (tests/test_slam_run.py, tests/test_batch.py).

Why the last bits differ there: OpenBLAS splits a product's sums over its threads, so its
rounding depends on the thread count (the command line sets one BLAS thread before numpy
loads, a Python process that imported numpy first has one per core); OpenBLAS called from
two Python threads at once may run each call on fewer threads. An iterative fit then stops
at a slightly different point within its stopping rule, and what follows inherits that.

The bounds (|got - want| <= RTOL |want| + ATOL[unit]):
- RTOL = 1e-6: scipy's least_squares (the ceiling's room fit, the dot's centre fit) stops
  when its step falls below xtol = 1e-8 of the solution, the dot's Gauss-Newton below 1e-5 px
  on coordinates of >= 10 px (1e-6); values derived from them (heights, sigmas, covariances)
  are smooth functions of those solutions whose conditioning we allow up to 100.
- ATOL for values near zero, by unit: a metre quantity moves by at most the room fit's last
  step, xtol times a solution of <= 10 (m, rad): DELTA_M = 1e-7 m; a pixel by the dot's
  centre tolerance, 1e-5 px (calibkit's Gauss-Newton GN_TOL_PX); an angle by DELTA_M over a
  corner's lever of >= 1 m; a covariance entry (m^2) by 2 sigma DELTA_M with sigma <= 1 cm
  (the corners and maps tested are mm-level); a chi-square (NIS, ANEES) by 2 sqrt(chi2) DELTA_M /
  sigma_min with chi2 <= 100 (the gates) and sigma_min = 1 mm, a corner's least sigma: 2e-3.
- A value the code rounds to d decimals (d = 1..4: both sides hold no more) may flip its
  last digit on a change in the 17th: one unit of that decimal.
"""

import math

RTOL = 1e-6
DELTA_M = 1e-7
ATOL = {
    "m": DELTA_M,
    "px": 1e-5,
    "rad": DELTA_M / 1.0,
    "deg": math.degrees(DELTA_M / 1.0),
    "m2": 2 * 0.01 * DELTA_M,
    "chi2": 2 * math.sqrt(100.0) * DELTA_M / 1e-3,
    "1": DELTA_M,  # unitless ratios and directions of O(1)
}
# keys whose name carries no unit suffix
NAMED_UNITS = {"nis": "chi2", "anees": "chi2", "pixel": "px", "px": "px", "dot_px": "px", "corners": "px"}


def unit_of(key):
    """The unit of a float leaf under key (its suffix, or NAMED_UNITS, else unitless)."""
    if key in NAMED_UNITS:
        return NAMED_UNITS[key]
    for suffix in ("m2", "px", "rad", "deg", "m"):
        if key.endswith("_" + suffix):
            return suffix
    return "1"


def _rounding_unit(got, want):
    """10**-d for the least d in 1..4 at which both values are already rounded (an output
    the code rounds to d decimals), else 0."""
    for d in range(1, 5):
        if want != round(want) and round(want, d) == want:
            return 1.5 * 10.0 ** -d if round(got, d) == got else 0.0  # one unit, not two
    return 0.0


def tolerance(key, got, want):
    return max(RTOL * abs(want) + ATOL[unit_of(key)], _rounding_unit(got, want))


def assert_agree(got, want, path="$", key=""):
    """got and want, JSON-like documents, agree (module docstring); the first disagreement
    fails, named by its path. A list's items take the key of the list."""
    if isinstance(want, float) and isinstance(got, float):
        if math.isnan(want) or math.isnan(got):
            assert math.isnan(want) and math.isnan(got), f"{path}: {got!r} != {want!r}"
            return
        tol = tolerance(key, got, want)
        assert abs(got - want) <= tol, f"{path}: {got!r} != {want!r} (|diff| {abs(got - want):.3g} > {tol:.3g})"
    elif isinstance(want, dict):
        assert isinstance(got, dict) and list(got) == list(want), f"{path}: keys {list(got)} != {list(want)}"
        for k in want:
            assert_agree(got[k], want[k], f"{path}.{k}", k)
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), f"{path}: length {len(got)} != {len(want)}"
        for i, (g, w) in enumerate(zip(got, want)):
            assert_agree(g, w, f"{path}[{i}]", key)
    else:
        assert type(got) is type(want) and got == want, f"{path}: {got!r} != {want!r}"
