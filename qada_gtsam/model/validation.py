"""Input checks shared by the public functions: clear ``ValueError``s instead of silent NaNs."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def as_finite_array(value: ArrayLike, name: str, *, last_dim: int | None = None,
                    ndim: int | None = None) -> NDArray[np.float64]:
    """Convert ``value`` to a float64 array and check that it is finite and well shaped.

    Parameters
    ----------
    value : array_like
        The input.
    name : str
        Its name in error messages.
    last_dim : int, optional
        Required size of the last axis.
    ndim : int, optional
        Required number of dimensions.

    Raises
    ------
    ValueError
        If the array has the wrong shape or holds NaN or infinite values.
    """
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {type(value).__name__}: {exc}") from None
    if ndim is not None and array.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimension(s), got shape {array.shape}")
    if last_dim is not None and (array.ndim == 0 or array.shape[-1] != last_dim):
        raise ValueError(f"{name} must have shape (..., {last_dim}), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        bad = int(np.size(array) - np.count_nonzero(np.isfinite(array)))
        raise ValueError(f"{name} holds {bad} non-finite value(s) (NaN or inf); remove or repair them")
    return array


def check_positive(value: float, name: str) -> float:
    """Return ``value`` as float if it is finite and > 0, else raise ``ValueError``."""
    number = float(value)
    if not np.isfinite(number) or number <= 0.0:
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return number
