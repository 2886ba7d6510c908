"""calibkit's gauge of the OCam parameters, and their standard deviations in it.

A model's params are ``layout.params_info(N)``: (a0, a2..aN, cx, cy, c, d, e), N + 5
numbers. The affine's d is tied to e (a symmetric stretch): a free d would trade
one degree of freedom with a common roll about the optical axis. So calibration
optimises N + 4 intrinsics xi = ``layout.intrinsics_info(N)`` = (a0, a2..aN, cx, cy, c, e),
and a model file's ``params_stdev`` (N + 5, in params order) carries d's sigma as a copy of e's.

The stdevs are marginal 1-sigma values: a model file stores no covariance, so
what is propagated from them here is a DIAGONAL covariance that ignores the
correlations between parameters (for a calibrated fisheye those of a0 with the
polynomial and of cx, cy with the board poses are strong). It measures the
sampling error of the calibration as the file states it, not model error.
"""

from functools import cache

import numpy as np

from . import layout


def _frozen(index):
    a = np.array(index, dtype=np.intp)
    a.setflags(write=False)  # cached and shared by every caller
    return a


@cache
def _param_sources(order: int) -> np.ndarray:
    """For each parameter, the position of the intrinsic that gives it: d takes e's."""
    xi = layout.intrinsics_info(order)
    return _frozen([xi.index("e" if name == "d" else name) for name in layout.params_info(order)])


@cache
def _intrinsic_sources(order: int) -> np.ndarray:
    """For each intrinsic, its position among the params."""
    names = layout.params_info(order)
    return _frozen([names.index(name) for name in layout.intrinsics_info(order)])


def full_params(xi, order: int):
    """Optimised intrinsics (N + 4,) -> the model's params (N + 5,), d = e.

    A gather, so numpy arrays stay numpy and jax arrays (and tracers) stay jax."""
    return xi[_param_sources(order)]


def reduced_params(params, order: int) -> np.ndarray:
    """Model params (N + 5,) -> optimised intrinsics (N + 4,); d is dropped (tied to e).

    Also maps a params-ordered stdev vector to the intrinsics' stdevs."""
    return np.asarray(params)[_intrinsic_sources(order)]


def diagonal_sigma(grad_xi, stdev, order: int) -> float | None:
    """1-sigma of a scalar whose gradient over the optimised intrinsics is grad_xi
    (N + 4,), from the params' stdev (N + 5,) as a diagonal covariance (correlations
    ignored; see the module docstring). None when there is no stdev."""
    if stdev is None:
        return None
    sd = reduced_params(stdev, order)
    return float(np.sqrt(np.sum((np.asarray(grad_xi, float) * sd) ** 2)))


def centre_stdev(stdev, order: int) -> np.ndarray | None:
    """(sigma_cx, sigma_cy), px, of the distortion centre; None when there is no stdev."""
    if stdev is None:
        return None
    return np.array(layout.centre(stdev, order), float)
