"""Expected improvement of the fused fitness on the surrogate, and the search for its maximum.

Reference: docs/method.md §6 (the paper's eqs. 30-35) for the fitness ``F = h(T) + Â`` of
:func:`objectives.fitness.fused_fitness`; Jones et al., "Efficient Global Optimization of
Expensive Black-Box Functions", J. Global Optim. 13 (1998), for expected improvement; Ament
et al., "Unexpected Improvements to Expected Improvement for Bayesian Optimization", NeurIPS
2023, for its logarithm (BoTorch's ``qLogExpectedImprovement``).

Every model-based proposal of a campaign is made here, whatever ``[campaign] surrogate``: the
surrogate (:class:`~agent.model.surrogate.TwoKernelGPR`, with the priors its mode asks for)
is refitted to the completed trials, and the next point maximises::

    EI(x) = E[ max(0, F_best − F(T(x), A(x))) ],   F_best = min_i F(μ_T(x_i), μ_A(x_i))

with ``(T, A)`` joint posterior samples of the surrogate's BoTorch model
(:class:`~agent.model.surrogate.SurrogateModel`, raw units) at ``x``; ``F_best`` is taken at
the posterior means of the trials, so a lucky noisy measurement is not the bar; ``Â`` is
normalised over the observed vibration range widened by :data:`VIB_RANGE_PAD`. With
``[campaign] acquisition = "constrained"`` the objective is ``−A`` under the constraint
``T <= Td`` (BoTorch's smooth feasibility weighting) and ``best`` the least posterior-mean
vibration of the trials whose posterior-mean cycle time meets Td. The acquisition is
BoTorch's ``qLogExpectedImprovement`` on quasi-random base samples shared by every
candidate (seeded: a point's value does not depend on the batch it is evaluated in, and a
resumed campaign proposes the same point again); ``EI = exp`` of its value is what the
ledger records and ``early_stop_ei`` compares.

One search entry, :func:`maximize`. Its candidates are the same in every mode
(:func:`candidates`): a scrambled Sobol set of the box plus Gaussian perturbations around the
best trials, where the fitness' narrow ridge along ``T = Td`` goes on; the best distinct ones
start a local search that uses the model's gradients where it has them:

* with gradients (no vibration prior: the GPs and ``T_model`` are torch code end to end):
  BoTorch's ``optimize_acqf``, L-BFGS-B on the unit cube from those starts;
* without (the vibration prior ``φ`` is numpy code: the door path's commanded acceleration
  and an FFT): Nelder-Mead from them, side by side with one posterior call per step for all
  of them (:func:`agent.model.search.run_in_lockstep`).
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from botorch.acquisition.logei import qLogExpectedImprovement
from botorch.acquisition.objective import GenericMCObjective, MCAcquisitionObjective
from botorch.exceptions.warnings import OptimizationWarning
from botorch.optim import optimize_acqf
from botorch.sampling import SobolQMCNormalSampler
from numpy.typing import ArrayLike, NDArray
from scipy.stats import qmc
from torch import Tensor

from agent.model.priors import phi_threads
from agent.model.search import BatchFitness, distinct_starts, nelder_mead_polish, run_in_lockstep
from agent.model.surrogate import DTYPE, INPUTS, TwoKernelGPR, torch_threads
from objectives.fitness import fused_fitness, vibration_range

Objective = Literal["fused", "constrained"]
# Tuned by us: the normalisation range of Â inside the acquisition is the observed vibration
# range widened by this fraction of its span on both sides. F clips Â to [0, 1); without
# the margin a sample quieter than the quietest observation would score exactly like it, and
# when the quietest observation is also the incumbent the improvement (and its gradient)
# would vanish. With 0.5 the observed data map into [0.25, 0.75].
VIB_RANGE_PAD = 0.5
# Ours, measured on the benchmark problems: posterior draws per point (quasi-random, shared).
N_SAMPLES = 128
# Gradient search (BoTorch optimize_acqf): L-BFGS-B from this many of the best distinct
# candidates, chosen by the trials-to-target benchmark (BoTorch's and Ax's defaults: 20
# restarts, up to 2000 iterations with 20 line-search steps): robot time, not proposal time,
# is what a campaign spends. F jumps at T = Td, so line searches end "ABNORMAL" now and then;
# the best point found is kept. Starting from Sobol points alone (BoTorch's raw samples) the
# plain surrogate needed 17 instead of 12.5 trials to 5 % on paper/hard (4 seeds): the starts
# rarely lay on the ridge along T = Td that the local candidates follow.
NUM_RESTARTS = 10
MAXITER = 100
MAXLS = 10
# Ours (the candidates): Sobol points of the box, and perturbations (σ = LOCAL_STEP of the box
# per input) around each of the LOCAL_CENTRES best trials by posterior-mean score.
N_SOBOL_POINTS = 512
LOCAL_CENTRES = 4
N_LOCAL = 64
LOCAL_STEP = 0.05
# Ours: Nelder-Mead refinement from this many distinct best candidates, each this many calls.
NM_STARTS = 3
NM_MAXFEV = 40
# Ours: points of one batch are at least this far apart (unit cube, Euclidean).
BATCH_MIN_DISTANCE = 0.05
# The unit cube's 2³ vertices, always among the candidates (see candidates).
VERTICES = np.array(list(itertools.product((0.0, 1.0), repeat=len(INPUTS))))


class FusedFitnessObjective(MCAcquisitionObjective):
    r"""MC objective ``−F(T, A)`` to maximise, on raw-unit posterior samples (docs/method.md §6).

    Parameters
    ----------
    td_s : float
        Required cycle time ``Td``, s.
    vib_lo, vib_hi : float
        Normalisation range of the vibration ``A``, m/s².

    Examples
    --------
    >>> obj = FusedFitnessObjective(0.8, 2.0, 4.0)
    >>> obj(torch.tensor([[[0.7, 3.0]]]))
    tensor([[-0.5000]])
    """

    def __init__(self, td_s: float, vib_lo: float, vib_hi: float) -> None:
        super().__init__()
        self.td_s, self.vib_lo, self.vib_hi = float(td_s), float(vib_lo), float(vib_hi)
        fused_fitness(self.td_s, self.vib_lo, self.td_s, self.vib_lo, self.vib_hi)  # validates

    def forward(self, samples: Tensor, X: Tensor | None = None) -> Tensor:
        """``−F`` of ``sample_shape x batch_shape x q x 2`` samples (T in s, A in m/s²) -> ``... x q``."""
        return -fused_fitness(samples[..., 0], samples[..., 1], self.td_s, self.vib_lo, self.vib_hi)


def padded_vibration_range(vibration: ArrayLike, pad: float = VIB_RANGE_PAD) -> tuple[float, float]:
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


@dataclass(frozen=True)
class Acquisition:
    """The acquisition of one proposal and what it was built from.

    Attributes
    ----------
    function : qLogExpectedImprovement
        On the surrogate's :class:`~agent.model.surrogate.SurrogateModel` (unit-cube inputs).
    trial_scores : ndarray of shape (n,)
        Each completed trial's score by the posterior mean, lower is better (``F``, or the
        vibration with ``inf`` where the cycle time misses Td): ranks the trials.
    """

    function: qLogExpectedImprovement
    trial_scores: NDArray[np.float64]


def build_acquisition(gp: TwoKernelGPR, td_s: float, *, objective: Objective = "fused",
                      seed: int = 0) -> Acquisition:
    """The log expected improvement of ``objective`` on the fitted ``gp`` (module docstring).

    Parameters
    ----------
    gp : TwoKernelGPR
        Fitted to the completed trials (``X_train_``, ``Y_train_``).
    td_s : float
        Required cycle time, s.
    objective : {"fused", "constrained"}
        ``−F``, or ``−A`` subject to ``T <= Td``.
    seed : int
        Seeds the quasi-random base samples.
    """
    mean, _ = gp.predict(gp.X_train_)
    sampler = SobolQMCNormalSampler(sample_shape=torch.Size([N_SAMPLES]), seed=seed)
    if objective == "fused":
        vib_range = padded_vibration_range(gp.Y_train_[:, 1])
        scores = np.asarray(fused_fitness(mean[:, 0], mean[:, 1], td_s, *vib_range), dtype=float)
        function = qLogExpectedImprovement(gp.model_, best_f=-float(scores.min()), sampler=sampler,
                                           objective=FusedFitnessObjective(td_s, *vib_range))
    elif objective == "constrained":
        scores = np.where(mean[:, 0] <= td_s, mean[:, 1], np.inf)
        # None feasible yet: any feasible point improves on the loudest trial.
        best = float(scores.min()) if np.isfinite(scores).any() else float(mean[:, 1].max())
        function = qLogExpectedImprovement(
            gp.model_, best_f=-best, sampler=sampler,
            objective=GenericMCObjective(lambda samples, X=None: -samples[..., 1]),
            constraints=[lambda samples: samples[..., 0] - td_s])
    else:
        raise ValueError(f"objective must be 'fused' or 'constrained', got {objective!r}")
    return Acquisition(function, scores)


def log_ei_of_unit(acquisition: Acquisition, unit: ArrayLike) -> NDArray[np.float64]:
    """The log expected improvement of each point alone (``q = 1``) at unit-cube rows ``unit``
    (m, 3) -> (m,); one posterior call."""
    U = torch.as_tensor(np.asarray(unit, dtype=float).reshape(-1, 1, len(INPUTS)), dtype=DTYPE)
    with torch.no_grad(), torch_threads():
        return acquisition.function(U).numpy()


def expected_improvement(gp: TwoKernelGPR, X: ArrayLike, td_s: float, *, objective: Objective = "fused",
                         seed: int = 0) -> NDArray[np.float64]:
    """``EI`` at raw points ``X`` (m, 3), mm/s, mm/s², mm/s³ -> (m,): dimensionless for the fused
    fitness, m/s² for the constrained vibration; each point alone."""
    lo, span = gp.bounds_[0], gp.bounds_[1] - gp.bounds_[0]
    unit = (np.asarray(X, dtype=float).reshape(-1, len(INPUTS)) - lo) / span
    return np.exp(log_ei_of_unit(build_acquisition(gp, td_s, objective=objective, seed=seed), unit))


def maximize(acquisition: Acquisition, gp: TwoKernelGPR, q: int, seed: int) -> NDArray[np.float64]:
    """``q`` distinct unit-cube points of high acquisition value, best first, shape (q, 3).

    Both searches start from the best of the same candidates (:func:`candidates`): with
    gradients (``gp.model_.differentiable``) BoTorch's L-BFGS-B (``optimize_acqf``) from the
    :data:`NUM_RESTARTS` best distinct ones (``q > 1``: one point at a time, each given the
    ones before as pending); without, Nelder-Mead from the :data:`NM_STARTS` best, the batch
    being the best local optima found, at least :data:`BATCH_MIN_DISTANCE` apart.
    """
    if gp.model_.differentiable:
        return _gradient_search(acquisition, gp, q, seed)
    return _gradient_free_search(acquisition, gp, q, seed)


def candidates(acquisition: Acquisition, gp: TwoKernelGPR, seed: int) -> NDArray[np.float64]:
    """The search's candidate points on the unit cube, shape (N_SOBOL_POINTS + LOCAL_CENTRES *
    N_LOCAL + 2³, 3): a scrambled Sobol set of the box, Gaussian perturbations (σ =
    :data:`LOCAL_STEP` per input) around the :data:`LOCAL_CENTRES` best trials by
    posterior-mean score, where the fitness' narrow ridge along ``T = Td`` is most likely to
    continue (a space-filling set alone rarely lands on it), and the box's vertices
    (:data:`VERTICES`): a limit's optimum often sits at its bounds (full jerk, least
    acceleration, top speed), and where the cycle-time constraint leaves only a thin sliver of a
    corner feasible no Sobol point lands in it (the stiff MuJoCo cell at the loose Td, README)."""
    lo, span = gp.bounds_[0], gp.bounds_[1] - gp.bounds_[0]
    rng = np.random.default_rng(seed)
    sobol = qmc.Sobol(len(INPUTS), scramble=True, seed=rng).random(N_SOBOL_POINTS)
    centres = (gp.X_train_[np.argsort(acquisition.trial_scores, kind="stable")[:LOCAL_CENTRES]] - lo) / span
    local = np.clip(np.repeat(centres, N_LOCAL, axis=0)
                    + LOCAL_STEP * rng.standard_normal((len(centres) * N_LOCAL, len(INPUTS))), 0.0, 1.0)
    return np.vstack([sobol, local, VERTICES])


def _gradient_search(acquisition: Acquisition, gp: TwoKernelGPR, q: int, seed: int) -> NDArray[np.float64]:
    unit = candidates(acquisition, gp, seed)
    cube = torch.stack([torch.zeros(len(INPUTS), dtype=DTYPE), torch.ones(len(INPUTS), dtype=DTYPE)])
    chosen: list[Tensor] = []
    with torch_threads(), warnings.catch_warnings():
        # F's step at T = Td ends some line searches "ABNORMAL"; the best point found is kept,
        # and a retry from fresh starts would only double the time.
        warnings.simplefilter("ignore", OptimizationWarning)
        for _ in range(q):
            acquisition.function.set_X_pending(torch.cat(chosen) if chosen else None)
            values = log_ei_of_unit(acquisition, unit)
            order = np.argsort(-values, kind="stable")
            starts = distinct_starts(unit, order, NUM_RESTARTS, BATCH_MIN_DISTANCE)
            initial = torch.as_tensor(unit[starts], dtype=DTYPE).unsqueeze(-2)  # (restarts, 1, 3)
            point, _ = optimize_acqf(acquisition.function, bounds=cube, q=1, num_restarts=len(starts),
                                     batch_initial_conditions=initial,
                                     options={"maxiter": MAXITER, "maxls": MAXLS},
                                     retry_on_optimization_warning=False)
            chosen.append(point.detach())
        acquisition.function.set_X_pending(None)
    return torch.cat(chosen).numpy().reshape(q, len(INPUTS))


def _gradient_free_search(
    acquisition: Acquisition, gp: TwoKernelGPR, q: int, seed: int
) -> NDArray[np.float64]:
    unit = candidates(acquisition, gp, seed)

    def value(u: NDArray[np.float64]) -> NDArray[np.float64]:
        return log_ei_of_unit(acquisition, np.clip(u, 0.0, 1.0))

    with phi_threads():  # the candidates' φ over the cores: the same numbers, sooner
        values = value(unit)
    order = np.argsort(-values, kind="stable")

    def refine(i: int) -> Callable[[BatchFitness], tuple[float, NDArray[np.float64]]]:
        def task(request: BatchFitness) -> tuple[float, NDArray[np.float64]]:
            u, neg, _ = nelder_mead_polish(lambda u: -float(request(u[None, :])[0]), unit[i],
                                           -float(values[i]), maxfev=NM_MAXFEV)
            return -neg, u
        return task

    # The searches run side by side, one pooled posterior call per step; each sees the values it
    # would see alone (shared base samples), so the result is that of running them one by one.
    starts = distinct_starts(unit, order, max(NM_STARTS, q), BATCH_MIN_DISTANCE)
    found = run_in_lockstep(value, [refine(i) for i in starts])
    found += [(float(values[i]), unit[i]) for i in order]  # fall-backs if the refined ones merge
    found.sort(key=lambda item: -item[0])
    chosen: list[NDArray[np.float64]] = []
    for _, u in found:
        if all(np.linalg.norm(u - c) >= BATCH_MIN_DISTANCE for c in chosen):
            chosen.append(u)
        if len(chosen) == q:
            break
    return np.array(chosen)


@dataclass(frozen=True)
class Proposal:
    """The next trial: ``params`` {"v": mm/s, "a": mm/s², "j": mm/s³} and the expected
    improvement there (alone; dimensionless for the fused fitness, m/s² constrained; >= 0)."""

    params: dict[str, float]
    expected_improvement: float


def propose(gp: TwoKernelGPR, td_s: float, *, q: int = 1, seed: int = 0,
            objective: Objective = "fused") -> list[Proposal]:
    """The ``q`` next trials on the fitted ``gp``: :func:`build_acquisition`, then :func:`maximize`.

    Parameters
    ----------
    gp : TwoKernelGPR
        Fitted to the completed trials.
    td_s : float
        Required cycle time, s.
    q : int
        Points wanted (a batch for ``q`` identical cells).
    seed : int
        Seeds the base samples and the search (a resumed campaign proposes the same points).
    objective : {"fused", "constrained"}
        ``[campaign] acquisition``.
    """
    if not (isinstance(q, int) and q >= 1):
        raise ValueError(f"q must be a positive integer, got {q!r}")
    acquisition = build_acquisition(gp, td_s, objective=objective, seed=seed)
    unit = maximize(acquisition, gp, q, seed)
    ei = np.exp(log_ei_of_unit(acquisition, unit))
    raw = gp.bounds_[0] + np.clip(unit, 0.0, 1.0) * (gp.bounds_[1] - gp.bounds_[0])
    return [Proposal({name: float(x) for name, x in zip(INPUTS, row, strict=True)}, float(value))
            for row, value in zip(raw, ei, strict=True)]
