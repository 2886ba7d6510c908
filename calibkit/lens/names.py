"""The OCam model's names and parameter layout: plain Python, no jax, so that a
model file can be read and checked without loading jax."""

ORDERS = range(2, 7)


def lensmodel_name(order: int) -> str:
    return f"ocam{int(order)}"


def order_of(lensmodel: str) -> int:
    """'ocam4' -> 4; ValueError for anything else."""
    if (not isinstance(lensmodel, str) or not lensmodel.startswith("ocam") or not lensmodel[4:].isdigit()
            or int(lensmodel[4:]) not in ORDERS):
        raise ValueError(f"unknown lens model {lensmodel!r} (known: ocam2 .. ocam6)")
    return int(lensmodel[4:])


def params_info(order: int) -> list:
    return ["a0"] + [f"a{k}" for k in range(2, order + 1)] + ["cx", "cy", "c", "d", "e"]


def n_params(order: int) -> int:
    return order + 5
