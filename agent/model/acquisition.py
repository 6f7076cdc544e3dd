"""Expected improvement of the priority-fused fitness ``F`` (docs/method.md §6), two ways.

* For Ax's BoTorch node (``surrogate = "plain"`` / ``"cycle_time"``): the noisy expected
  improvement of ``−F``, :class:`FusedFitnessAcquisition`.
* For the physics-informed campaign (``surrogate = "physics"``): a Monte-Carlo expected
  improvement on :class:`~agent.model.surrogate.TwoKernelGPR` and its gradient-free search,
  :func:`propose` (second part of this docstring).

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
:func:`agent.ax_engine.register_with_ax`.

Units: the campaign's BoTorch node runs with *no* Ax outcome transforms (no ``Winsorize``,
``BilogY`` or ``StandardizeY``) and a BoTorch ``Standardize`` outcome transform inside each
GP, so the model's posterior, its training data and hence the samples ``−F`` sees are in raw
units (s, m/s²). ``tests/agent/model/test_acquisition.py`` checks ``F`` inside Ax against
``fused_fitness`` on the raw data.

Cycle-time prior (``[campaign] surrogate = "cycle_time"``, :mod:`agent.model.priors`): the
``cycle_time`` metric Ax models is then the residual ``T − T_model(x)``, and the objective
adds ``T_model`` of each point back to the cycle-time samples before ``F``. The points
``X`` the objective receives are in Ax's unit cube (``UnitX``); they are mapped back to raw
units over the search box passed as the ``bounds`` option. ``T_model`` is operator-only
torch code, so the acquisition optimiser's gradients w.r.t. ``X`` include it.

The physics-informed campaign's proposals (``[campaign] surrogate = "physics"``): Jones et
al. (1998) for expected improvement.

The next trial maximises the expected improvement of ``−F`` over the best trial so far::

    EI(x) = E[ max(0, F_best − F(T(x), A(x))) ],   F_best = min_i F(μ_T(x_i), μ_A(x_i))

with ``(T, A)`` drawn from the surrogate's posterior at ``x`` (:class:`~agent.model.surrogate.
TwoKernelGPR` with both physics priors; ``F_best`` by the posterior means at the observed
points, so a lucky noisy measurement is not the bar) and ``Â`` normalised over the observed
vibration range widened as in the Ax acquisition (:func:`agent.model.acquisition.
padded_vibration_range`).

Why not Ax's BoTorch node: the vibration prior ``φ`` is refitted from the recordings before
every proposal, while the data Ax stores for a trial are fixed; and ``φ`` is numpy code (the
door path's commanded acceleration and an FFT), so the acquisition has no gradient in ``x``
for L-BFGS-B. The search is therefore gradient-free: a scrambled Sobol set of the box plus
Gaussian perturbations around the best trials, then Nelder-Mead from the best distinct
candidates, all on the unit cube (the Nelder-Mead runs side by side, one posterior call per
step for all of them: :func:`agent.model.search.run_in_lockstep`). The campaign attaches the point to Ax
(``attach_trial``), so the ledger and the Ax experiment hold it like any other trial.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from ax.generators.torch.botorch_modular.acquisition import Acquisition
from botorch.acquisition.acquisition import AcquisitionFunction
from botorch.acquisition.objective import MCAcquisitionObjective, PosteriorTransform
from botorch.models.model import Model
from numpy.typing import ArrayLike, NDArray
from scipy.stats import qmc
from torch import Tensor

from agent.model.priors import CycleTimePrior
from agent.model.search import BatchFitness, distinct_starts, nelder_mead_polish, run_in_lockstep
from agent.model.surrogate import DTYPE, INPUTS, OUTPUTS, TwoKernelGPR, torch_threads
from objectives.fitness import fused_fitness, vibration_range

CYCLE_TIME = "cycle_time"  # metric names, shared with agent.ax_engine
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
        (:meth:`agent.model.priors.CycleTimePrior.as_options`).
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


# -------------------------------------------------------------- the physics campaign's proposals
# Ours, measured on the benchmark problems (a few seconds per proposal on 2 cores, most of it
# in φ): posterior draws per point (common random numbers within one proposal).
N_SAMPLES = 128
# Ours: Sobol points of the box, and perturbations (σ = LOCAL_STEP of the box per input) around
# each of the LOCAL_CENTRES best trials by posterior-mean fitness.
N_SOBOL_POINTS = 512
LOCAL_CENTRES = 4
N_LOCAL = 64
LOCAL_STEP = 0.05
# Ours: Nelder-Mead refinement from this many distinct best candidates, each this many calls.
NM_STARTS = 3
NM_MAXFEV = 40
# Ours: points of one batch are at least this far apart (unit cube, Euclidean).
BATCH_MIN_DISTANCE = 0.05


@dataclass(frozen=True)
class Proposal:
    """The next trial: ``params`` {"v": mm/s, "a": mm/s², "j": mm/s³} and its expected
    improvement of the fused fitness (dimensionless, >= 0)."""

    params: dict[str, float]
    expected_improvement: float


def fused_expected_improvement(
    gp: TwoKernelGPR, X: ArrayLike, td_s: float, vib_range: tuple[float, float], best_f: float,
    *, n_samples: int = N_SAMPLES, seed: int = 0, shared_draws: bool = False,
) -> NDArray[np.float64]:
    """Monte-Carlo ``EI`` of ``−F`` at rows ``X`` (m, 3), raw units -> (m,), dimensionless.

    Each point's marginal posterior is sampled (``q = 1``) from standard-normal base samples
    drawn after seeding torch with ``seed``: one independent set per row (``shared_draws =
    False``; the same ``seed`` gives the same draws for the same number of points), or the one
    set a lone point gets, for every row (``shared_draws``: a point's value then does not
    depend on the batch it comes in, so local searches can pool their points).
    """
    X = np.asarray(X, dtype=float).reshape(-1, 3)
    with torch.no_grad(), torch_threads(), torch.random.fork_rng():
        torch.manual_seed(seed)
        # What the posterior's own ``rsample`` draws: (points, outputs, samples) ...
        base = torch.randn(1 if shared_draws else len(X), len(OUTPUTS), n_samples, dtype=DTYPE)
        post = gp.posterior(torch.as_tensor(X[:, None, :], dtype=DTYPE))
        # ... in the layout ``rsample_from_base_samples`` takes: (samples, points, q = 1, outputs).
        base = base.expand(len(X), -1, -1).permute(2, 0, 1).unsqueeze(2)
        draws = post.rsample_from_base_samples(torch.Size([n_samples]), base).numpy()[..., 0, :]  # (S, m, 2)
    fitness = fused_fitness(draws[..., 0], draws[..., 1], td_s, *vib_range)
    return np.maximum(best_f - fitness, 0.0).mean(axis=0)


def propose(gp: TwoKernelGPR, td_s: float, *, q: int = 1, seed: int = 0) -> list[Proposal]:
    """The ``q`` distinct points of greatest :func:`fused_expected_improvement` in the box.

    Parameters
    ----------
    gp : TwoKernelGPR
        Fitted to the completed trials (its ``X_train_``, ``Y_train_`` are the observations).
    td_s : float
        Required cycle time, s.
    q : int
        Points wanted (a batch for ``q`` identical cells): the best local optima of EI found
        from distinct starts, at least :data:`BATCH_MIN_DISTANCE` apart, best first. (A
        heuristic batch: EI is not recomputed as if the first points had been measured.)
    seed : int
        Seeds the Sobol set, the perturbations and the posterior draws (a resumed campaign
        proposes the same points again).
    """
    if q < 1:
        raise ValueError(f"q must be >= 1, got {q!r}")
    lo, span = gp.bounds_[0], gp.bounds_[1] - gp.bounds_[0]
    vib_range = padded_vibration_range(gp.Y_train_[:, 1])
    mean, _ = gp.predict(gp.X_train_)
    observed_f = np.asarray(fused_fitness(mean[:, 0], mean[:, 1], td_s, *vib_range))
    best_f = float(observed_f.min())

    rng = np.random.default_rng(seed)
    sobol = qmc.Sobol(3, scramble=True, seed=rng).random(N_SOBOL_POINTS)
    centres = (gp.X_train_[np.argsort(observed_f)[:LOCAL_CENTRES]] - lo) / span
    local = np.clip(np.repeat(centres, N_LOCAL, axis=0)
                    + LOCAL_STEP * rng.standard_normal((len(centres) * N_LOCAL, 3)), 0.0, 1.0)
    unit = np.vstack([sobol, local])

    def ei_of_unit(u: NDArray[np.float64], shared_draws: bool = False) -> NDArray[np.float64]:
        return fused_expected_improvement(gp, lo + np.clip(u, 0.0, 1.0) * span, td_s, vib_range,
                                          best_f, seed=seed, shared_draws=shared_draws)

    ei = ei_of_unit(unit)
    if not np.any(ei > 0):  # nothing improves in any draw: rank by the posterior-mean fitness
        ei = -np.asarray(fused_fitness(*gp.predict(lo + unit * span)[0].T, td_s, *vib_range))
    order = np.argsort(-ei)

    def refine(i: int) -> Callable[[BatchFitness], tuple[float, NDArray[np.float64]]]:
        def task(request: BatchFitness) -> tuple[float, NDArray[np.float64]]:
            u, neg_ei, _ = nelder_mead_polish(lambda u: -float(request(u[None, :])[0]), unit[i],
                                              -float(ei[i]), maxfev=NM_MAXFEV)
            return -neg_ei, u
        return task

    # The searches run side by side, one pooled posterior call per step; each sees the values it
    # would see alone (shared draws), so the result is that of running them one after another.
    starts = distinct_starts(unit, order, max(NM_STARTS, q), BATCH_MIN_DISTANCE)
    found = run_in_lockstep(lambda u: ei_of_unit(u, shared_draws=True), [refine(i) for i in starts])
    found += [(float(ei[i]), unit[i]) for i in order]  # fall-backs if the refined ones merge
    found.sort(key=lambda item: -item[0])
    chosen: list[tuple[float, NDArray[np.float64]]] = []
    for value, u in found:
        if all(np.linalg.norm(u - c) >= BATCH_MIN_DISTANCE for _, c in chosen):
            chosen.append((value, u))
        if len(chosen) == q:
            break
    return [Proposal({name: float(x) for name, x in zip(INPUTS, lo + u * span, strict=True)},
                     max(value, 0.0)) for value, u in chosen]
