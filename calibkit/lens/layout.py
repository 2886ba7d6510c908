"""The OCam model's names and the layout of its parameter vector: the one module that knows
where each number sits. Plain Python and slicing, no jax, so that a model file is read and
checked without loading it.

``ocamN`` (N, the polynomial order, 2..6) has ``params`` (N + 5,), in this order::

    a0, a2, ..., aN   g(rho) = a0 + a2 rho^2 + ... + aN rho^N (a1 = 0), a_k in px^(1 - k)
    cx, cy            the distortion centre, px (x = column, y = row, 0-based)
    c, d, e           the affine A = [[1, e], [d, c]] (unitless): pixel q = A s + (cx, cy)

The calibration optimises the *intrinsics* (N + 4,) = a0, a2..aN, cx, cy, c, e: the gauge
ties d to e (lens.gauge). A vector of standard deviations has its parameters' layout.

The accessors slice and never copy or convert: numpy arrays stay numpy, jax arrays (and
tracers) stay jax. Code that needs positions (Jacobian columns, covariance blocks, masks)
takes them from :func:`params_index` and :func:`intrinsics_index`.
"""

from functools import cache
from typing import NamedTuple

import numpy as np

ORDERS = range(2, 7)


FIELD_TAG = "-field"


def lensmodel_name(order: int, field_shape=None) -> str:
    """'ocam4', or with a sensor field of nx by ny coefficients (lens.field) 'ocam4-field16x12'."""
    name = f"ocam{int(order)}"
    return name if field_shape is None else f"{name}{FIELD_TAG}{int(field_shape[0])}x{int(field_shape[1])}"


def _parse(lensmodel):
    """(order, field shape or None) of a lens model name; ValueError for anything else."""
    known = "ocam2 .. ocam6, each optionally with a sensor field: ocam4-field16x12"
    if not isinstance(lensmodel, str) or not lensmodel.startswith("ocam"):
        raise ValueError(f"unknown lens model {lensmodel!r} (known: {known})")
    head, _, tail = lensmodel[4:].partition(FIELD_TAG)
    shape = tail.split("x") if tail else None
    if (not head.isdigit() or int(head) not in ORDERS
            or (FIELD_TAG in lensmodel and (len(shape or ()) != 2 or not all(v.isdigit() for v in shape)))):
        raise ValueError(f"unknown lens model {lensmodel!r} (known: {known})")
    return int(head), None if shape is None else (int(shape[0]), int(shape[1]))


def order_of(lensmodel: str) -> int:
    """'ocam4' (or 'ocam4-field16x12') -> 4; ValueError for anything else."""
    return _parse(lensmodel)[0]


def field_shape(lensmodel: str):
    """(nx, ny) of a field model's sensor field (lens.field), None without one."""
    return _parse(lensmodel)[1]


def n_model_params(lensmodel: str) -> int:
    """Length of a model's params: the OCam ones, then its sensor field's block."""
    from . import field
    order, shape = _parse(lensmodel)
    return n_params(order) + (0 if shape is None else field.size(*shape))


def model_params_info(lensmodel: str) -> list:
    """Names of a model's params: :func:`params_info`, then a field block's (lens.field)."""
    order, shape = _parse(lensmodel)
    names = params_info(order)
    if shape is None:
        return names
    nx, ny = shape
    return (names + ["field_nx", "field_ny", "field_x_lo", "field_y_lo", "field_x_hi", "field_y_hi"]
            + [f"f{c}[{i},{j}]" for c in "xy" for i in range(nx) for j in range(ny)])


def ocam_part(params, order: int):
    """The OCam model's own params (N + 5,): a field model's (lens.field) without its block."""
    return params[:n_params(order)]


def field_block(params, order: int):
    """The sensor field's numbers at the end of params (lens.field): empty without a field."""
    return params[n_params(order):]


def params_info(order: int) -> list:
    """Names of the parameters, in params order."""
    return ["a0"] + [f"a{k}" for k in range(2, order + 1)] + ["cx", "cy", "c", "d", "e"]


def intrinsics_info(order: int) -> list:
    """Names of the optimised intrinsics, in their order (params without d)."""
    return [n for n in params_info(order) if n != "d"]


def n_params(order: int) -> int:
    return order + 5


def n_intrinsics(order: int) -> int:
    return order + 4


def n_poly(order: int) -> int:
    """Number of polynomial coefficients: a0, a2..aN."""
    return order


def poly_exponents(order: int) -> tuple:
    """The power of rho each coefficient multiplies: (0, 2, 3, ..., N)."""
    return (0,) + tuple(range(2, order + 1))


class Index(NamedTuple):
    """Positions in a vector of one layout: ``poly`` and ``centre`` slices, the others ints.
    ``d`` is None in the intrinsics, where d is not a number of its own (it is e)."""
    poly: slice
    cx: int
    cy: int
    c: int
    d: int | None
    e: int
    size: int

    @property
    def centre(self) -> slice:
        return slice(self.cx, self.cy + 1)


@cache
def params_index(order: int) -> Index:
    n = n_poly(order)
    return Index(slice(0, n), n, n + 1, n + 2, n + 3, n + 4, n_params(order))


@cache
def intrinsics_index(order: int) -> Index:
    n = n_poly(order)
    return Index(slice(0, n), n, n + 1, n + 2, None, n + 3, n_intrinsics(order))


# ---- accessors of a params (or params-ordered stdev) vector (N + 5,)

def a0(params):
    """g(0), px: the focal length at the distortion centre (the same position at every order)."""
    return params[0]


def poly(params, order: int):
    """(N,) a0, a2..aN."""
    return params[params_index(order).poly]


def centre(params, order: int):
    """(2,) cx, cy, px."""
    return params[params_index(order).centre]


def cde(params, order: int):
    """(3,) the affine's c, d, e."""
    i = params_index(order)
    return params[i.c:i.e + 1]


def coefficients(poly, xp=np):
    """(..., N + 1) ascending coefficients of g, the fixed a1 = 0 in place, of poly (..., N) =
    a0, a2..aN (one lens or a batch of them); xp is numpy or jax.numpy."""
    poly = xp.asarray(poly)
    return xp.concatenate([poly[..., :1], xp.zeros_like(poly[..., :1]), poly[..., 1:]], axis=-1)


def poly_of_coefficients(coef):
    """(..., N) a0, a2..aN of ascending coefficients (..., N + 1) whose a1 is dropped (the
    inverse of :func:`coefficients`)."""
    coef = np.asarray(coef)
    return np.concatenate([coef[..., :1], coef[..., 2:]], axis=-1)


def poly_coefficients(params, order: int, xp=np):
    """(N + 1,) ascending coefficients of g(rho) = a0 + 0 rho + a2 rho^2 + ... + aN rho^N."""
    return coefficients(poly(params, order), xp)


def pack(poly, centre, cde) -> np.ndarray:
    """params (N + 5,) float64 from poly (N,) = a0, a2..aN, centre (2,) px and (c, d, e)."""
    return np.concatenate([np.asarray(poly, np.float64), np.asarray(centre, np.float64),
                           np.asarray(cde, np.float64)])
