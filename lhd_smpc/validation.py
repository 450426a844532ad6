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


# Plausibility limits, far beyond any LHD but well inside what the solvers handle: a finite but
# absurd value (a corrupt message, 1e30) is refused, naming it, before it reaches a solver, where
# it would overflow, stall or be dropped without a word.
MAX_SPEED = 50.0            # |v| [m/s]
MAX_POSITION = 1e8          # |x|, |y| [m]; UTM coordinates fit
MAX_SLIP_ESTIMATE = 1.0     # |alpha_hat|, |beta_hat| [rad]; the simulator's slip.MAX_SLIP is 0.5
MAX_ARTICULATION = math.pi  # |gamma| [rad]
MAX_LATERAL_ERROR = 1e3     # |e_d| [m]
MAX_CURVATURE = 1e3         # |e_c|, |kappa_p| [1/m]


def plausible(name, value, limit):
    """
    Check that ``value`` is a finite number with ``|value| <= limit``; return it as float.

    :raises ValueError: ``'non-finite <name>: ...'`` or ``'<name>: implausible ...'``, with the
        value and the limit
    """
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'non-finite {name}: {value!r}')
    if abs(value) > limit:
        raise ValueError(f'{name}: implausible {value:.6g} (|{name}| > {limit:g})')
    return value
