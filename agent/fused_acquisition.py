"""Noisy expected improvement of the priority-fused fitness, as an Ax ``Acquisition`` (docs/method.md §6).

Reference: docs/method.md §6 (the paper's eqs. 30-35) for the fitness
``F = h(T) + Â`` of :func:`objectives.fitness.fused_fitness`; Ament et al., "Unexpected
Improvements to Expected Improvement for Bayesian Optimization", NeurIPS 2023, for
``qLogNoisyExpectedImprovement``.

The acquisition value of a batch ``X`` (``q x 3``) is::

    log E[ max(0, max_j −F(T_j, A_j) − max_{x_b in X_baseline} −F(T_b, A_b)) ]

with ``(T, A)`` joint posterior samples of cycle time and vibration at ``X`` and the
observed points (both GPs, raw units). :class:`FusedFitnessObjective` is the MC objective
``−F``; :class:`FusedFitnessAcquisition` plugs it into Ax.

Why a custom Ax ``Acquisition`` (and not ``botorch_acqf_options={"objective": ...}``): Ax
JSON-encodes a generation node's ``generator_kwargs`` and has no encoder for MC objectives or
callables, so the objective must be *built* at generation time from plain options. This
class reads them from ``acquisition_options`` (floats and lists only, so a saved Ax client
round-trips) and overrides ``get_botorch_objective_and_transform``. It is registered by
:func:`agent.acquisition.register_with_ax`.

Units: the campaign's BoTorch node runs with *no* Ax outcome transforms (no ``Winsorize``,
``BilogY`` or ``StandardizeY``) and a BoTorch ``Standardize`` outcome transform inside each
GP, so the model's posterior, its training data and hence the samples ``−F`` sees are in raw
units (s, m/s²). ``tests/agent/test_fused_acquisition.py`` checks ``F`` inside Ax against
``fused_fitness`` on the raw data.

Cycle-time prior (``[campaign] surrogate = "cycle_time"``, :mod:`agent.physics_prior`): the
``cycle_time`` metric Ax models is then the residual ``T − T_model(x)``, and the objective
adds ``T_model`` of each point back to the cycle-time samples before ``F``. The points
``X`` the objective receives are in Ax's unit cube (``UnitX``); they are mapped back to raw
units over the search box passed as the ``bounds`` option. ``T_model`` is operator-only
torch code, so the acquisition optimiser's gradients w.r.t. ``X`` include it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from ax.generators.torch.botorch_modular.acquisition import Acquisition
from botorch.acquisition.acquisition import AcquisitionFunction
from botorch.acquisition.objective import MCAcquisitionObjective, PosteriorTransform
from botorch.models.model import Model
from torch import Tensor

from agent.physics_prior import CycleTimePrior
from objectives.fitness import fused_fitness, vibration_range

CYCLE_TIME = "cycle_time"  # metric names, shared with agent.acquisition
VIBRATION = "vibration"
# Tuned by us: the normalisation range of Â inside the acquisition is the observed vibration
# range widened by this fraction of its span on both sides. F clips Â to [0, 1); without
# the margin a sample quieter than the quietest observation would score exactly like it, and
# when the quietest observation is also the incumbent the improvement (and its gradient)
# would vanish. With 0.5 the observed data map into [0.25, 0.75].
VIB_RANGE_PAD = 0.5


class FusedFitnessObjective(MCAcquisitionObjective):
    r"""MC objective ``−F(T, A)`` to maximise, on raw-unit posterior samples (docs/method.md §6).

    Parameters
    ----------
    td_s : float
        Required cycle time ``Td``, s.
    vib_lo, vib_hi : float
        Normalisation range of the vibration ``A``, m/s².
    cycle_time_index, vibration_index : int
        Columns of the model's outputs holding ``T`` (s) and ``A`` (m/s²).
    cycle_time_prior : CycleTimePrior, optional
        When given, the ``T`` column holds the residual ``T − T_model`` and ``T_model(x)``
        is added back (needs ``X`` in :meth:`forward`).
    bounds : array_like of shape (2, 3), optional
        Search box (raw units) over which ``X`` was mapped to the unit cube; required with
        ``cycle_time_prior``.

    Examples
    --------
    >>> obj = FusedFitnessObjective(0.8, 2.0, 4.0, 0, 1)
    >>> obj(torch.tensor([[[0.7, 3.0]]]))
    tensor([[-0.5000]])
    """

    def __init__(
        self,
        td_s: float,
        vib_lo: float,
        vib_hi: float,
        cycle_time_index: int = 0,
        vibration_index: int = 1,
        cycle_time_prior: CycleTimePrior | None = None,
        bounds: Any = None,
    ) -> None:
        super().__init__()
        self.td_s = float(td_s)
        self.vib_lo = float(vib_lo)
        self.vib_hi = float(vib_hi)
        self.cycle_time_index = int(cycle_time_index)
        self.vibration_index = int(vibration_index)
        fused_fitness(self.td_s, self.vib_lo, self.td_s, self.vib_lo, self.vib_hi)  # validates
        self.cycle_time_prior = cycle_time_prior
        if cycle_time_prior is not None:
            box = np.asarray(bounds, dtype=float)
            if box.shape != (2, 3) or not np.all(box[1] > box[0]):
                raise ValueError(f"bounds must be a (2, 3) box with hi > lo, got {bounds!r}")
            self.register_buffer("_lo", torch.as_tensor(box[0], dtype=torch.float64))
            self.register_buffer("_span", torch.as_tensor(box[1] - box[0], dtype=torch.float64))

    def forward(self, samples: Tensor, X: Tensor | None = None) -> Tensor:
        """``−F`` of ``sample_shape x batch_shape x q x m`` samples -> ``... x q``.

        ``X`` (``batch_shape x q x 3``, unit cube) is needed only with a cycle-time prior.
        """
        cycle_time = samples[..., self.cycle_time_index]
        vibration = samples[..., self.vibration_index]
        if self.cycle_time_prior is not None:
            if X is None:
                raise ValueError("FusedFitnessObjective with a cycle-time prior needs X")
            raw = self._lo.to(X) + X * self._span.to(X)  # unit cube -> mm/s, mm/s², mm/s³
            cycle_time = cycle_time + self.cycle_time_prior(raw)
        return -fused_fitness(cycle_time, vibration, self.td_s, self.vib_lo, self.vib_hi)


def padded_vibration_range(
    vibration: Any, pad: float = VIB_RANGE_PAD
) -> tuple[float, float]:
    """Observed vibration range ``(lo, hi)`` widened by ``pad × span`` each side, m/s².

    Parameters
    ----------
    vibration : array_like of shape (n,)
        Observed vibration indices, m/s².
    pad : float, default :data:`VIB_RANGE_PAD`
        Fraction of the span added below ``lo`` and above ``hi``; >= 0.
    """
    if not pad >= 0:
        raise ValueError(f"vib_range_pad must be >= 0, got {pad!r}")
    lo, hi = vibration_range(np.asarray(vibration, dtype=float))
    span = hi - lo
    return lo - pad * span, hi + pad * span


class FusedFitnessAcquisition(Acquisition):
    """Ax ``Acquisition`` whose MC objective is ``−F`` of :class:`FusedFitnessObjective`.

    Use it with ``botorch_acqf_class=qLogNoisyExpectedImprovement``. The experiment's
    optimization config stays "minimise vibration subject to ``cycle_time <= Td``" (so Ax's
    bookkeeping, e.g. its best-point logic, means the same thing as in the constrained mode);
    this class replaces Ax's objective and drops the outcome constraint, which ``F`` already
    encodes as its penalty ``h(T)``.

    ``options`` (Ax's ``acquisition_options``, plain JSON data):

    ``td_s`` : float, required
        Required cycle time, s.
    ``vib_range`` : [float, float] or None, default None
        Fixed normalisation range of the vibration, m/s². ``None``: the range of the observed
        vibrations at generation time, widened by ``vib_range_pad``.
    ``vib_range_pad`` : float, default :data:`VIB_RANGE_PAD`
    ``cycle_time_prior`` : {"stroke_mm": mm, "dwell_s": s} or None, default None
        The analytic cycle time the ``cycle_time`` metric is a residual against
        (:meth:`agent.physics_prior.CycleTimePrior.as_options`).
    ``bounds`` : [[lo_v, lo_a, lo_j], [hi_v, hi_a, hi_j]], required with ``cycle_time_prior``
        The search box, raw units (to map Ax's unit-cube points back).
    """

    def _subset_model(
        self,
        model: Model,
        objective_weights: Tensor,
        outcome_constraints: tuple[Tensor, Tensor] | None = None,
    ) -> tuple[Model, Tensor, tuple[Tensor, Tensor] | None]:
        # Both outputs enter F; keep the model whole and leave the constraint to h(T).
        return model, objective_weights, None

    def get_botorch_objective_and_transform(
        self,
        botorch_acqf_class: type[AcquisitionFunction],
        model: Model,
        objective_weights: Tensor,
        outcome_constraints: tuple[Tensor, Tensor] | None = None,
        X_observed: Tensor | None = None,
        learned_objective_preference_model: Model | None = None,
    ) -> tuple[MCAcquisitionObjective | None, PosteriorTransform | None]:
        return self.fused_objective(), None

    def fused_objective(self) -> FusedFitnessObjective:
        """The objective ``−F`` for the current surrogate (its outcome order and data)."""
        if "td_s" not in self.options:
            raise ValueError("FusedFitnessAcquisition needs acquisition_options['td_s']")
        outcomes = list(self.surrogate.outcomes)
        for name in (CYCLE_TIME, VIBRATION):
            if name not in outcomes:
                raise ValueError(f"the surrogate models {outcomes}, missing {name!r}")
        fixed = self.options.get("vib_range")
        if fixed is not None:
            vib_lo, vib_hi = (float(x) for x in fixed)
        else:
            vib_lo, vib_hi = padded_vibration_range(
                self._observed(VIBRATION), self.options.get("vib_range_pad", VIB_RANGE_PAD)
            )
        prior = self.options.get("cycle_time_prior")
        return FusedFitnessObjective(
            td_s=self.options["td_s"],
            vib_lo=vib_lo,
            vib_hi=vib_hi,
            cycle_time_index=outcomes.index(CYCLE_TIME),
            vibration_index=outcomes.index(VIBRATION),
            cycle_time_prior=None if prior is None else CycleTimePrior.from_options(prior),
            bounds=self.options.get("bounds"),
        )

    def _observed(self, name: str) -> Tensor:
        """Training observations of one metric, raw units, shape ``(n,)``."""
        for dataset in self.surrogate.training_data:
            if name in dataset.outcome_names:
                return dataset.Y[..., dataset.outcome_names.index(name)].reshape(-1)
        raise ValueError(f"no training data for metric {name!r}")
