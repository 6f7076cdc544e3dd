"""The Ax campaign front door: Sobol then BoTorch, two modes, rebuilt copies that propose alike."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ax.core.utils import extract_pending_observations
from ax.generators.torch.botorch_modular.input_constructors.covar_modules import (
    covar_module_argparse,
)
from ax.storage.botorch_modular_registry import CLASS_TO_REVERSE_REGISTRY
from botorch.models import SingleTaskGP
from botorch.utils.datasets import SupervisedDataset
from gpytorch.kernels import Kernel

from agent import ax_engine
from agent.model.kernels import TwoScaleRBFKernel
from objectives.fitness import fused_fitness

BOX = {"v": (1000.0, 3000.0), "a": (20000.0, 80000.0), "j": (500000.0, 2500000.0)}
LO = np.array([1000.0, 20000.0, 500000.0])
HI = np.array([3000.0, 80000.0, 2500000.0])
SEM = {"cycle_time": 0.002, "vibration": 0.05}
TD_S = 0.7
N_SOBOL = 5  # the plain Ax loop as the thresholds below were tuned (the default is ax_engine.N_SOBOL_TRIALS)
N_BO = 8
BOX_MID = {k: 0.5 * (lo + hi) for k, (lo, hi) in BOX.items()}


def cell(params: dict[str, float]) -> dict[str, float]:
    """Cheap analytic stand-in for the robot (s, m/s²): a smooth cycle time falling with v and
    a, a vibration rising with v with a sinusoidal valley. Feasible optimum A ≈ 2.09."""
    u = (np.array([params["v"], params["a"], params["j"]]) - LO) / (HI - LO)
    return {
        "cycle_time": 0.5 + 0.4 * (1 - u[0]) ** 2 + 0.1 * (1 - u[1]),
        "vibration": 2 + 3 * u[0] + 0.8 * np.sin(12 * u[0] + 3 * u[2]),
    }


def true_fitness(params: dict[str, float]) -> float:
    result = cell(params)
    return float(fused_fitness(result["cycle_time"], result["vibration"], TD_S, 2.0, 5.5))


def in_box(params: dict[str, float]) -> bool:
    return all(BOX[k][0] <= params[k] <= BOX[k][1] for k in BOX)


def run(client: ax_engine.AxCampaign, n_trials: int) -> list[dict[str, float]]:
    """Propose, run on :func:`cell`, complete; the proposed parameters in order."""
    proposed = []
    for _ in range(n_trials):
        for index, params in ax_engine.propose(client).items():
            proposed.append(params)
            ax_engine.complete(client, index, cell(params), SEM)
    return proposed


@pytest.fixture(scope="module", params=["fused", "constrained"])
def campaign(request: pytest.FixtureRequest) -> tuple[str, ax_engine.AxCampaign, list[dict[str, float]]]:
    client = ax_engine.make_client(BOX, TD_S, mode=request.param, n_sobol=N_SOBOL, seed=0)
    return request.param, client, run(client, N_SOBOL + N_BO)


def _node_of(client: ax_engine.AxCampaign, index: int) -> str | None:
    return ax_engine.generation_node(client, index)


def _rebuilt(client: ax_engine.AxCampaign) -> ax_engine.AxCampaign:
    """A fresh client given what ``client`` holds, as a campaign rebuilds its own from the
    ledger (agent.ax_engine.Optimizer.rebuild): every trial attached under its index with its
    outcome, the Sobol sequence going on after the Sobol trials."""
    settings = ax_engine.campaign_settings(client)
    statuses = ax_engine.trial_statuses(client)
    copy = ax_engine.make_client(
        BOX, settings["td_s"], mode=settings["mode"], n_sobol=settings["n_sobol"], seed=settings["seed"],
        sobol_drawn=sum(_node_of(client, i) == "Sobol" for i in statuses))
    observed = ax_engine.observations(client)
    for index, status in statuses.items():
        assert ax_engine.attach(copy, ax_engine.parameters(client, index)) == index
        if status == "completed":
            data = observed[index]
            ax_engine.complete(copy, index, {m: data[m][0] for m in data}, {m: data[m][1] for m in data})
        elif status == "failed":
            ax_engine.mark_failed(copy, index, "copied")
        elif status == "abandoned":
            ax_engine.mark_abandoned(copy, index)
    return copy


def _close(a: dict[int, dict[str, float]], b: dict[int, dict[str, float]]) -> bool:
    return a.keys() == b.keys() and all(
        np.allclose([a[i][k] for k in BOX], [b[i][k] for k in BOX], rtol=1e-6) for i in a
    )


# ---------------------------------------------------------------- configure
def test_make_client_configures_box_metrics_and_strategy() -> None:
    client = ax_engine.make_client(BOX, TD_S, seed=7)
    params = client.experiment.search_space.parameters
    assert {k: (p.lower, p.upper) for k, p in params.items()} == BOX
    config = client.experiment.optimization_config
    assert config.objective.metric_names == ["vibration"] and config.objective.minimize
    (constraint,) = config.outcome_constraints
    assert constraint.metric_names == ["cycle_time"] and constraint.bound == TD_S
    assert list(client.strategy.nodes_by_name) == ["Sobol", "BoTorch"]
    assert ax_engine.campaign_settings(client) == {
        "seed": 7, "mode": "fused", "td_s": TD_S, "n_sobol": ax_engine.N_SOBOL_TRIALS,
        "cycle_time_prior": None,
    }


@pytest.mark.parametrize(
    "kwargs",
    [{"mode": "greedy"}, {"td_s": 0.0}, {"td_s": float("nan")}, {"n_sobol": 1}, {"n_sobol": 2.5}],
)
def test_bad_options_raise(kwargs: dict) -> None:
    options = {"td_s": TD_S, **kwargs}
    with pytest.raises(ValueError):
        ax_engine.make_client(BOX, **options)


def test_bad_completions_raise() -> None:
    client = ax_engine.make_client(BOX, TD_S)
    (index,) = ax_engine.propose(client)
    with pytest.raises(ValueError, match="keys"):
        ax_engine.complete(client, index, {"cycle_time": 0.7})
    with pytest.raises(ValueError, match="finite"):
        ax_engine.complete(client, index, {"cycle_time": 0.7, "vibration": float("inf")})
    with pytest.raises(ValueError, match=">= 0"):
        ax_engine.complete(client, index, cell(BOX_MID), {"cycle_time": -1.0, "vibration": 0.1})
    with pytest.raises(ValueError, match="q"):
        ax_engine.propose(client, q=0)
    assert ax_engine.trial_statuses(client) == {index: "running"}


def test_registration_is_idempotent_and_fills_kernel_shapes() -> None:
    ax_engine.register_with_ax()
    ax_engine.register_with_ax()
    assert CLASS_TO_REVERSE_REGISTRY[Kernel]["TwoScaleRBFKernel"] is TwoScaleRBFKernel
    dataset = SupervisedDataset(
        X=torch.rand(5, 3), Y=torch.rand(5, 2), feature_names=list(BOX),
        outcome_names=["cycle_time", "vibration"],
    )
    kwargs = covar_module_argparse(
        TwoScaleRBFKernel, dataset=dataset, botorch_model_class=SingleTaskGP
    )
    assert kwargs == {"ard_num_dims": 3, "batch_shape": torch.Size([2])}


# ---------------------------------------------------------------- conduct
def test_sobol_start_is_seeded_and_in_bounds() -> None:
    first = [ax_engine.propose(ax_engine.make_client(BOX, TD_S, n_sobol=N_SOBOL, seed=s), q=N_SOBOL)
             for s in (3, 3, 4)]
    assert first[0] == first[1] != first[2]
    assert len(first[0]) == N_SOBOL and all(in_box(p) for p in first[0].values())


def test_both_modes_propose_in_bounds_model_candidates(campaign) -> None:
    _, client, proposed = campaign
    assert len(proposed) == N_SOBOL + N_BO
    assert all(in_box(p) for p in proposed)
    nodes = [_node_of(client, i) for i in range(N_SOBOL + N_BO)]
    assert nodes == ["Sobol"] * N_SOBOL + ["BoTorch"] * N_BO
    assert set(ax_engine.trial_statuses(client).values()) == {"completed"}
    observed = ax_engine.observations(client)
    assert observed[0]["vibration"] == pytest.approx((cell(proposed[0])["vibration"], SEM["vibration"]))


def test_short_loop_improves_on_sobol(campaign) -> None:
    mode, _, proposed = campaign
    best_sobol = min(true_fitness(p) for p in proposed[:N_SOBOL])
    best_bo = min(true_fitness(p) for p in proposed[N_SOBOL:])
    assert best_bo < best_sobol, mode
    assert best_bo < 0.3  # feasible, A < 3.05 m/s² (Sobol's best: 3.35; optimum ≈ 2.09)


def test_a_rebuilt_copy_proposes_the_same_candidate(campaign) -> None:
    mode, client, _ = campaign
    copy = _rebuilt(client)
    expected = ax_engine.propose(copy)
    assert _node_of(client, N_SOBOL + N_BO - 1) == "BoTorch"
    assert _node_of(copy, N_SOBOL + N_BO - 1) is None  # attached, and yet BoTorch goes on
    assert [_node_of(copy, i) for i in expected] == ["BoTorch"]
    # the live client proposes the same (the failure mark keeps the shared fixture free of pending)
    live = ax_engine.propose(client)
    ax_engine.mark_failed(client, next(iter(live)), "test only")
    assert _close(live, expected), mode


def test_the_sobol_sequence_goes_on_after_the_points_drawn() -> None:
    whole = ax_engine.propose(ax_engine.make_client(BOX, TD_S, n_sobol=N_SOBOL, seed=3), q=N_SOBOL)
    rest = ax_engine.propose(ax_engine.make_client(BOX, TD_S, n_sobol=N_SOBOL, seed=3, sobol_drawn=2),
                               q=N_SOBOL)
    assert list(rest.values())[: N_SOBOL - 2] == list(whole.values())[2:]
    with pytest.raises(ValueError, match="sobol_drawn"):
        ax_engine.make_client(BOX, TD_S, sobol_drawn=-1)


def test_batch_of_distinct_candidates(campaign) -> None:
    _, client, _ = campaign
    copy = _rebuilt(client)
    batch = ax_engine.propose(copy, q=3)
    assert len(batch) == 3 and all(in_box(p) for p in batch.values())
    points = np.array([[p[k] for k in BOX] for p in batch.values()])
    assert np.unique(points.round(6), axis=0).shape[0] == 3
    assert {_node_of(copy, i) for i in batch} == {"BoTorch"}


def test_batch_straddling_the_transition_and_waiting_for_data() -> None:
    client = ax_engine.make_client(BOX, TD_S, n_sobol=3, seed=1)
    assert len(ax_engine.propose(client, q=5)) == 3  # the Sobol budget, then no data yet
    assert ax_engine.propose(client) == {}
    for index in (0, 1):
        ax_engine.complete(client, index, cell(ax_engine.parameters(client, index)), SEM)
    batch = ax_engine.propose(client, q=2)  # BoTorch, with trial 2 still pending
    assert [_node_of(client, i) for i in batch] == ["BoTorch", "BoTorch"]


def test_failed_is_not_pending_abandoned_is(campaign) -> None:
    _, client, _ = campaign
    copy = _rebuilt(client)
    batch = ax_engine.propose(copy, q=2)
    failed, abandoned = sorted(batch)
    ax_engine.mark_failed(copy, failed, "IMU disconnected")
    ax_engine.mark_abandoned(copy, abandoned)
    statuses = ax_engine.trial_statuses(copy)
    assert (statuses[failed], statuses[abandoned]) == ("failed", "abandoned")
    pending = extract_pending_observations(copy.experiment)
    pending_trials = {obs.trial_index for obs in pending["vibration"]}
    assert abandoned in pending_trials and failed not in pending_trials
    # and a rebuild keeps it that way
    pending = extract_pending_observations(_rebuilt(copy).experiment)
    assert {obs.trial_index for obs in pending["vibration"]} == pending_trials
