"""The number check the core's settings and arguments share: a ``ValueError`` names the field."""

import math

import numpy as np

# What counts as a real number: Python's (bool excluded), and with NUMPY_REALS numpy scalars.
REALS = (int, float)
NUMPY_REALS = (int, float, np.integer, np.floating)


def finite_number(name, value, low=None, strict=False, types=REALS):
    """
    Check that ``value`` is a finite real number, at least ``low`` if given; return it as float.

    :param name: the field or argument named in the error
    :param low: lower bound: ``value >= low``, or ``value > low`` when ``strict``
    :param types: the accepted types (:data:`REALS` or :data:`NUMPY_REALS`); ``bool`` never is
    :raises ValueError: ``'<name>: expected a number'``, ``'must be finite'`` or ``'must be >=
        (>) <low>'``, with the value
    """
    if isinstance(value, bool) or not isinstance(value, types):
        raise ValueError(f'{name}: expected a number, got {value!r}')
    if not math.isfinite(value):
        raise ValueError(f'{name}: must be finite, got {value!r}')
    if low is not None and (value <= low if strict else value < low):
        raise ValueError(f'{name}: must be {">" if strict else ">="} {low:g}, got {value!r}')
    return float(value)
