"""Proposals of the physics-informed campaign (``[campaign] surrogate = "physics"``).

Reference: docs/method.md §6 for the fused fitness ``F = h(T) + Â``; Jones et al. (1998) for
expected improvement.

The next trial maximises the expected improvement of ``−F`` over the best trial so far::

    EI(x) = E[ max(0, F_best − F(T(x), A(x))) ],   F_best = min_i F(μ_T(x_i), μ_A(x_i))

with ``(T, A)`` drawn from the surrogate's posterior at ``x`` (:class:`~agent.surrogate.
TwoKernelGPR` with both physics priors; ``F_best`` by the posterior means at the observed
points, so a lucky noisy measurement is not the bar) and ``Â`` normalised over the observed
vibration range widened as in the Ax acquisition (:func:`agent.fused_acquisition.
padded_vibration_range`).

Why not Ax's BoTorch node: the vibration prior ``φ`` is refitted from the recordings before
every proposal, while the data Ax stores for a trial are fixed; and ``φ`` is numpy code (the
door path's commanded acceleration and an FFT), so the acquisition has no gradient in ``x``
for L-BFGS-B. The search is therefore gradient-free: a scrambled Sobol set of the box plus
Gaussian perturbations around the best trials, then Nelder-Mead from the best distinct
candidates, all on the unit cube (the Nelder-Mead runs side by side, one posterior call per
step for all of them: :func:`agent.ga.run_in_lockstep`). The campaign attaches the point to Ax
(``attach_trial``), so the ledger and the Ax experiment hold it like any other trial.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from scipy.stats import qmc

from agent.fused_acquisition import padded_vibration_range
from agent.ga import BatchFitness, distinct_starts, nelder_mead_polish, run_in_lockstep
from agent.surrogate import DTYPE, INPUTS, OUTPUTS, TwoKernelGPR, torch_threads
from objectives.fitness import fused_fitness

# Ours, measured on the benchmark problems (a few seconds per proposal on 2 cores, most of it
# in φ): posterior draws per point (common random numbers within one proposal).
N_SAMPLES = 128
# Ours: Sobol points of the box, and perturbations (σ = LOCAL_STEP of the box per input) around
# each of the LOCAL_CENTRES best trials by posterior-mean fitness.
N_SOBOL = 512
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
    sobol = qmc.Sobol(3, scramble=True, seed=rng).random(N_SOBOL)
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
