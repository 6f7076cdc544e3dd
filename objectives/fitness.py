"""Priority-fused fitness of a candidate: cycle-time constraint first, vibration second.

Reconstruction of the paper's eqs. 33–34 (docs/method.md §6)::

    F(x) = h(T(x)) + Â(x)
    Â    = clip((A − A_lo) / (A_hi − A_lo), 0, 1 − ε)
    h(T) = 0                      if T ≤ Td
           1 + (T − Td) / Td      otherwise

so every candidate that meets the required cycle time ``Td`` scores in ``[0, 1)`` and every
candidate that misses it scores in ``[1, ∞)``, however small its vibration (rule 1); among
feasible candidates the quieter one wins (rule 2).

:func:`fused_fitness` is written with operators only (``+ - * / > abs``), no ``np.``/``torch.``
calls, so the same function runs on Python floats, numpy arrays and torch tensors (the agent
calls it on posterior samples, keeping autograd through the vibration term).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

# Ours: keeps Â strictly below 1 so a feasible candidate can never tie an infeasible one.
A_HAT_MAX = 1.0 - 1e-9
# Ours: relative width given to a degenerate range (all observed vibrations equal).
_MIN_RELATIVE_SPAN = 1e-6


def _relu(x: Any) -> Any:
    """``max(x, 0)`` with operators only; exact in floating point (returns 0 or ``x``)."""
    return (x + abs(x)) / 2


def _clip(x: Any, lo: float, hi: float) -> Any:
    """``min(max(x, lo), hi)`` with operators only; the result never leaves ``[lo, hi]``."""
    above_lo = lo + _relu(x - lo)
    return hi - _relu(hi - above_lo)


def _check_scalar(name: str, value: Any) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite scalar, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name} must be a finite scalar, got {value!r}")
    return number


def normalised_vibration(vibration: Any, vib_lo: float, vib_hi: float) -> Any:
    """Vibration mapped into ``[0, 1)`` over the range ``[vib_lo, vib_hi]`` (docs/method.md §6).

    Parameters
    ----------
    vibration : float, ndarray or torch.Tensor of any shape
        Vibration index ``A``, m/s².
    vib_lo, vib_hi : float
        Range of ``A`` over the data, m/s², ``vib_hi > vib_lo``.

    Returns
    -------
    Same type and shape as ``vibration``
        ``Â = clip((A − vib_lo)/(vib_hi − vib_lo), 0, 1 − 1e-9)``, dimensionless.
    """
    lo = _check_scalar("vib_lo", vib_lo)
    hi = _check_scalar("vib_hi", vib_hi)
    if not hi > lo:
        raise ValueError(f"vib_hi must be > vib_lo, got vib_lo={vib_lo!r}, vib_hi={vib_hi!r}")
    return _clip((vibration - lo) / (hi - lo), 0.0, A_HAT_MAX)


def cycle_time_penalty(cycle_time_s: Any, td_s: float) -> Any:
    """Constraint term ``h(T)``: 0 if ``T ≤ Td`` else ``1 + (T − Td)/Td`` (docs/method.md §6).

    Parameters
    ----------
    cycle_time_s : float, ndarray or torch.Tensor of any shape
        Cycle time ``T``, s.
    td_s : float
        Required cycle time ``Td``, s, > 0.

    Returns
    -------
    Same type and shape as ``cycle_time_s``
        Penalty, dimensionless: 0 when feasible, > 1 when not.
    """
    td = _check_scalar("td_s", td_s)
    if td <= 0:
        raise ValueError(f"td_s must be > 0, got {td_s!r}")
    return (cycle_time_s > td) * (1.0 + (cycle_time_s - td) / td)


def fused_fitness(
    cycle_time_s: Any, vibration: Any, td_s: float, vib_lo: float, vib_hi: float
) -> Any:
    """Priority-fused fitness ``F = h(T) + Â`` to minimise (docs/method.md §6, eqs. 33–34).

    Parameters
    ----------
    cycle_time_s : float, ndarray or torch.Tensor
        Cycle time ``T``, s; broadcastable with ``vibration``.
    vibration : float, ndarray or torch.Tensor
        Vibration index ``A``, m/s².
    td_s : float
        Required cycle time ``Td``, s, > 0.
    vib_lo, vib_hi : float
        Normalisation range of ``A``, m/s² (see :func:`vibration_range`).

    Returns
    -------
    Broadcast of the inputs, same array type
        Fitness: in ``[0, 1)`` for ``T ≤ Td``, in ``[1, ∞)`` otherwise.

    Examples
    --------
    >>> fused_fitness(0.7, 3.0, 0.8, 2.0, 4.0)
    0.5
    >>> fused_fitness(0.88, 3.0, 0.8, 2.0, 4.0) > 1.0
    True
    """
    return cycle_time_penalty(cycle_time_s, td_s) + normalised_vibration(vibration, vib_lo, vib_hi)


def vibration_range(vibration: ArrayLike) -> tuple[float, float]:
    """Normalisation range ``(lo, hi)`` of the vibration index from observed data (docs/method.md §6).

    Parameters
    ----------
    vibration : array_like of shape (n,)
        Observed vibration indices, m/s², at least one, all finite.

    Returns
    -------
    lo, hi : float
        ``min`` and ``max`` of the data, m/s². When they are equal, ``hi`` is widened to
        ``lo + 1e-6·max(|lo|, 1)`` so the range is never empty.
    """
    values = np.asarray(vibration, dtype=float).ravel()
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise ValueError(f"vibration must be a non-empty array of finite values, got {vibration!r}")
    lo, hi = float(values.min()), float(values.max())
    if hi <= lo:
        hi = lo + _MIN_RELATIVE_SPAN * max(abs(lo), 1.0)
    return lo, hi
