"""Physics-informed cycle-time surrogate: the analytic cycle time as the GP's prior mean.

Reference: METHOD.md §1 (jerk-limited time law, ``T = 2·(L/v_p + v_p/a_p + a_p/j + dwell)``)
and §5 (the two-kernel GPR kept on top). Selected by ``[campaign] surrogate = "physics"``
(default ``"plain"``).

The cycle time of a jerk-limited PPM is nearly predictable from ``(v, a, j)``, the path
length ``L`` and the dwell: :class:`CycleTimePrior` is that prediction ``T_model(x)``. With
the option on, the cycle-time GP is fitted to the *residual* ``r = T_measured − T_model(x)``
(the controller's deviation from the time law plus measurement noise), and ``T_model(x)`` is
added back wherever a cycle time is predicted:

* in Ax (:mod:`agent.acquisition`), the metric ``cycle_time`` is *reported* as the residual
  (:func:`agent.acquisition.complete` subtracts ``T_model``; :func:`~agent.acquisition.
  observations` adds it back), and :class:`agent.fused_acquisition.FusedFitnessObjective`
  adds ``T_model`` of the candidate to every posterior sample before the fused fitness;
* in :class:`agent.surrogate.TwoKernelGPR` (polish, status, report), ``fit`` subtracts and
  ``posterior`` / ``predict`` / ``sample`` add back.

This is a GP with the deterministic prior mean ``T_model`` (no learned parameters), written
as a transformed output so it survives Ax's JSON snapshot: only two floats (``stroke_mm``,
``dwell_s``) are stored. Only the fused acquisition supports it: the constrained mode's Ax
outcome constraint ``cycle_time <= Td`` would apply to the residual, so
``acquisition = "constrained"`` with ``surrogate = "physics"`` is a config error.

The vibration GP is unchanged (see the issue's open part: an FRF-weighted harmonic prior).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from objectives.path import DoorPath
from objectives.profiles import cycle_time_ops


@dataclass(frozen=True)
class CycleTimePrior:
    """Analytic cycle time ``T_model(v, a, j)`` of the cell's PPM (METHOD.md §1).

    Parameters
    ----------
    stroke_mm : float
        Path length ``L`` (mm), the stroke of each move (``DoorPath.length_mm``).
    dwell_s : float
        Rest at each end of the path, s.

    Examples
    --------
    >>> prior = CycleTimePrior(stroke_mm=457.08, dwell_s=0.05)
    >>> round(float(prior([[2000.0, 50000.0, 2.5e6]])[0]), 4)
    0.6771
    """

    stroke_mm: float
    dwell_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.stroke_mm) and self.stroke_mm > 0):
            raise ValueError(f"stroke_mm must be positive and finite, got {self.stroke_mm!r}")
        if not (math.isfinite(self.dwell_s) and self.dwell_s >= 0):
            raise ValueError(f"dwell_s must be finite and >= 0, got {self.dwell_s!r}")

    def __call__(self, X: Any) -> Any:
        """``T_model`` of raw inputs.

        Parameters
        ----------
        X : array_like, ndarray or torch.Tensor of shape (..., 3)
            Rows ``(v, a, j)`` in mm/s, mm/s², mm/s³; torch tensors keep autograd.

        Returns
        -------
        Same type, shape (...)
            Cycle time, s.
        """
        if not hasattr(X, "shape"):
            X = np.asarray(X, dtype=float)
        return cycle_time_ops(self.stroke_mm, X[..., 0], X[..., 1], X[..., 2], self.dwell_s)

    def as_options(self) -> dict[str, float]:
        """Plain JSON data: ``{"stroke_mm": mm, "dwell_s": s}``."""
        return {"stroke_mm": float(self.stroke_mm), "dwell_s": float(self.dwell_s)}

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> CycleTimePrior:
        """The inverse of :meth:`as_options`."""
        return cls(stroke_mm=float(options["stroke_mm"]), dwell_s=float(options["dwell_s"]))

    @classmethod
    def from_cell(cls, cell: Any) -> CycleTimePrior:
        """From the config's ``[cell]`` table (``path_mm``, ``blend_radius_mm``, ``dwell_s``)."""
        path = DoorPath(cell.path_mm, cell.blend_radius_mm)
        return cls(stroke_mm=float(path.length_mm), dwell_s=float(cell.dwell_s))


def cycle_time_prior_for(config: Any) -> CycleTimePrior | None:
    """The prior a campaign config asks for: ``None`` unless ``[campaign] surrogate =
    "physics"`` (``config`` is an :class:`agent.config.Config`)."""
    if config.campaign.surrogate != "physics":
        return None
    return CycleTimePrior.from_cell(config.cell)
