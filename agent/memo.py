"""Remembered results of pure functions of arrays, within one process.

The campaign identifies the cell before every proposal from every trial so far, and parts of
that work see the same inputs each time (the Y span is measured on the first trials only, so
once they are in, its inputs stop changing). :func:`remembered` wraps such a function so a
repeated call with equal arguments returns the stored result instead of recomputing it.
Arguments are compared by value: arrays by dtype, shape and bytes, dataclasses field by field,
floats exactly. Nothing is written to disk: a resumed process computes afresh.
"""

from __future__ import annotations

import dataclasses
import functools
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any, TypeVar

import numpy as np

R = TypeVar("R")

# Ours: results kept per wrapped function; a campaign repeats only its latest inputs.
MAX_ENTRIES = 8


def value_key(value: Any) -> Hashable:
    """A hashable stand-in for ``value`` that is equal exactly when the values are equal."""
    if isinstance(value, np.ndarray):
        return ("ndarray", value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, list | tuple):
        return (type(value).__name__, tuple(value_key(item) for item in value))
    if isinstance(value, dict):
        return ("dict", tuple((value_key(k), value_key(v)) for k, v in sorted(value.items())))
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return (type(value).__qualname__,
                tuple(value_key(getattr(value, f.name)) for f in dataclasses.fields(value)))
    if isinstance(value, float | int | str | bool | np.number) or value is None:
        return (type(value).__name__, repr(value))  # repr of a float is exact
    raise TypeError(f"cannot remember calls with an argument of type {type(value).__name__}")


def remembered(function: Callable[..., R], max_entries: int = MAX_ENTRIES) -> Callable[..., R]:
    """``function`` with its last ``max_entries`` results kept, keyed by the argument values.

    Only for functions whose result depends on the arguments alone and is not modified by
    callers (the same object is returned to every equal call).

    Examples
    --------
    >>> calls = []
    >>> square = remembered(lambda x: calls.append(x) or x * x)
    >>> square(np.arange(3)), square(np.arange(3)), len(calls)
    (array([0, 1, 4]), array([0, 1, 4]), 1)
    """
    results: OrderedDict[Hashable, R] = OrderedDict()

    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> R:
        key = (value_key(args), value_key(kwargs))
        if key in results:
            results.move_to_end(key)
            return results[key]
        result = function(*args, **kwargs)
        results[key] = result
        if len(results) > max_entries:
            results.popitem(last=False)
        return result

    return wrapper
