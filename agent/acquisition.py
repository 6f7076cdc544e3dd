"""Choosing the next trials with Ax: Sobol start, then BO on the two-kernel GPs (docs/method.md §5-6).

Reference: docs/method.md §5 (surrogates), §6 (fused fitness) and "What this project changes";
Ax 1.3.1 ``ax.api.Client``.

This is the campaign's front door to Ax: plain data in and out (dicts of floats, ints,
strings), the ``Client`` kept as an opaque handle. A campaign loop reads::

    client = make_client(config["search"], td_s=0.8, mode="fused", n_sobol=5, seed=0)
    while ...:
        for index, params in propose(client, q=1).items():   # {"v": mm/s, "a": ..., "j": ...}
            ...run the trial...
            complete(client, index, mean={"cycle_time": T, "vibration": A},
                     sem={"cycle_time": sT, "vibration": sA})
        state["ax"] = snapshot(client)                         # JSON-safe dict
    client = restore(state["ax"])                              # on resume, any process

Generation strategy: ``n_sobol`` scrambled-Sobol trials (seeded), then a BoTorch node whose
surrogate is one ``SingleTaskGP`` per metric with :class:`~agent.kernels.TwoScaleRBFKernel`,
inputs mapped to the unit cube over the box (Ax's ``UnitX``) and ``Standardize`` outputs (the
recipe of :func:`agent.surrogate.build_gp`), refitted by maximum marginal likelihood at every
proposal.
Two acquisition modes, both ``qLogNoisyExpectedImprovement``:

* ``"fused"`` (default): on ``−F`` with ``F`` = :func:`objectives.fitness.fused_fitness` of
  joint posterior samples of (cycle time, vibration), via
  :class:`agent.fused_acquisition.FusedFitnessAcquisition`;
* ``"constrained"``: minimise vibration with the Ax outcome constraint ``cycle_time <= Td``.

The experiment always carries the optimization config "minimise ``vibration`` subject to
``cycle_time <= Td``"; the modes differ only in the acquisition.

Cycle-time prior (``cycle_time_prior``, ``[campaign] surrogate = "cycle_time"``; fused mode
only; :mod:`agent.physics_prior`, docs/method.md §1): the ``cycle_time`` metric stored in Ax is the
residual ``T − T_model(x)``. :func:`complete` subtracts ``T_model`` of the trial's
parameters, :func:`observations` adds it back, the fused objective adds it to every
posterior sample. The prior (two floats) and the search box live in the experiment's
properties and the node's ``acquisition_options``, so the snapshot round-trips. Ax's own
best-point logic (unused by quietframe) would see residuals.

Ax pitfalls (1.3.1, read in its source and checked in ``tests/agent``):

* :func:`register_with_ax` must run in every process before a snapshot is written or read
  (Ax's registries are keyed by class ``__name__`` and live in memory). Every function here
  calls it; call it yourself before using ``Client.save_to_json_file`` /
  ``load_from_json_file`` directly.
* ``Client.load_from_json_file`` does not restore the random seed. The seed is stored in the
  experiment's properties and :func:`restore` / :func:`load_client` / :func:`propose` re-apply
  it, so the same state proposes the same candidate after a reload.
* ``save_to_json_file`` writes in place; :func:`save_client` writes atomically instead.
* Ax's snapshot decoder pops keys from the dict it is given: :func:`restore` decodes a copy.
* After a reload the next candidate agrees to ~1e-9 relative, not bit for bit (the reloaded
  data reach the GP fit in a different floating-point order); compare with a tolerance.
* Ax's BoTorch defaults do not fit this problem: its ``MBM_X_trans`` leaves the inputs in
  raw units (1e3..2.5e6) for the acquisition optimiser, which then crawls, so the node uses
  ``Cont_X_trans`` (``UnitX``); its ``Y_trans`` would hand the objective standardised,
  winsorised outcomes and Ax passes ``outcome_transform=None`` to the model unless told
  otherwise, so the node drops ``Y_trans`` and gives each GP a ``Standardize``.
* Trials left RUNNING count as pending after a load (a BoTorch proposal treats them as
  ``X_pending``; the Sobol node counts them against its budget). A trial interrupted by a
  crash can simply be re-run with the same parameters and completed under the same index.
* ABANDONED trials also stay pending for ever and are never proposed again
  (:func:`mark_abandoned`); FAILED trials are not pending and their point may be proposed
  again (:func:`mark_failed`). Neither counts toward the Sobol budget.
* Report the SEM consistently per metric: always ``(mean, sem)`` for both metrics, or always
  ``sem=None`` (then each GP learns its noise). Mixing them splits the data into
  fixed-noise and inferred-noise observations of one metric.
* A multi-trial ``get_next_trials`` stops at the Sobol -> BoTorch transition (Ax sizes the
  call by the current node's remaining budget); :func:`propose` asks again. It may still
  return fewer than ``q`` trials, or none: the Sobol node never exceeds ``n_sobol`` trials
  and the BoTorch node waits for :data:`MIN_OBSERVED` completed trials.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from ax.adapter.registry import Cont_X_trans, Generators
from ax.api import Client, RangeParameterConfig
from ax.core.trial_status import TrialStatus
from ax.exceptions.core import DataRequiredError
from ax.exceptions.generation_strategy import MaxParallelismReachedException
from ax.generation_strategy.generation_node import GenerationNode
from ax.generation_strategy.generation_strategy import GenerationStrategy
from ax.generation_strategy.generator_spec import GeneratorSpec
from ax.generation_strategy.transition_criterion import MaxTrialsAwaitingData, MinTrials
from ax.generators.torch.botorch_modular.acquisition import Acquisition
from ax.generators.torch.botorch_modular.input_constructors.covar_modules import (
    covar_module_argparse,
)
from ax.generators.torch.botorch_modular.surrogate import SurrogateSpec
from ax.generators.torch.botorch_modular.utils import ModelConfig
from ax.storage.botorch_modular_registry import register_acquisition, register_kernel
from botorch.acquisition.logei import qLogNoisyExpectedImprovement
from botorch.models import SingleTaskGP
from botorch.models.model import Model
from botorch.models.transforms.outcome import Standardize
from botorch.utils.datasets import SupervisedDataset

from agent.fused_acquisition import CYCLE_TIME, VIBRATION, FusedFitnessAcquisition
from agent.kernels import TwoScaleRBFKernel
from agent.physics_prior import CycleTimePrior
from agent.state import atomic_write_bytes
from agent.surrogate import INPUTS, search_bounds, torch_threads

MODES = ("fused", "constrained")
METRICS = (CYCLE_TIME, VIBRATION)  # s, m/s²
N_SOBOL = 3  # default initial trials, as agent.config's default (chosen by the benchmark)
MIN_OBSERVED = 2  # completed trials before the first BO proposal (a GP needs two)
# Acquisition-optimiser effort, chosen by the trials-to-target benchmark (Ax's defaults: 20
# restarts from 1024 raw Sobol points, L-BFGS-B up to 2000 iterations with 20 line-search
# steps): fewer restarts and iterations cost trials to target on the six benchmark problems,
# and robot time, not proposal time, is what a campaign spends. F jumps at T = Td, so line
# searches still end "ABNORMAL" now and then; the best point found is kept (see
# "retry_on_optimization_warning").
NUM_RESTARTS = 10
RAW_SAMPLES = 512
MAXITER = 100
MAXLS = 10
_PROPERTIES_KEY = "quietframe"  # experiment property holding the seed, mode and Td
_REGISTERED = False


# ---------------------------------------------------------------- Ax registration
def _argparse_two_scale_rbf(
    covar_module_class: type[TwoScaleRBFKernel],
    botorch_model_class: type[Model] | None = None,
    dataset: SupervisedDataset | None = None,
    **kwargs: Any,
) -> dict[str, Any]:
    """Fill ``ard_num_dims`` and ``batch_shape`` from the dataset (Ax does neither for us)."""
    kwargs.pop("remove_task_features", None)
    if dataset is not None:
        kwargs.setdefault("ard_num_dims", dataset.X.shape[-1])
        n_out = dataset.Y.shape[-1]
        kwargs.setdefault("batch_shape", torch.Size([n_out]) if n_out > 1 else torch.Size([]))
    return kwargs


def register_with_ax() -> None:
    """Register quietframe's kernel and acquisition class with Ax (idempotent).

    Adds :class:`~agent.kernels.TwoScaleRBFKernel` and
    :class:`~agent.fused_acquisition.FusedFitnessAcquisition` to
    ``ax.storage.botorch_modular_registry`` (JSON encoding/decoding by class name) and an
    argument parser for the kernel to Ax's ``covar_module_argparse``. Must run in every
    process before a ``Client`` snapshot is saved or loaded.
    """
    global _REGISTERED
    if _REGISTERED:
        return
    register_kernel(TwoScaleRBFKernel)
    register_acquisition(FusedFitnessAcquisition)
    covar_module_argparse.register(TwoScaleRBFKernel)(_argparse_two_scale_rbf)
    _REGISTERED = True


# ---------------------------------------------------------------- configure
def _check_options(mode: str, td_s: float, n_sobol: int) -> None:
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if not (isinstance(td_s, int | float) and td_s > 0):
        raise ValueError(f"td_s must be a positive number of seconds, got {td_s!r}")
    if not (isinstance(n_sobol, int) and n_sobol >= MIN_OBSERVED):
        raise ValueError(f"n_sobol must be an integer >= {MIN_OBSERVED}, got {n_sobol!r}")


def _botorch_node(
    mode: str,
    td_s: float,
    vib_range: Sequence[float] | None,
    cycle_time_prior: CycleTimePrior | None = None,
    box: Sequence[Sequence[float]] | None = None,
) -> GenerationNode:
    """The model-based node: two-kernel GPs + qLogNEI, raw-unit outcomes (no Ax Y transforms)."""
    model_config = ModelConfig(
        botorch_model_class=SingleTaskGP,
        covar_module_class=TwoScaleRBFKernel,
        covar_module_options={"ard_num_dims": len(INPUTS)},
        outcome_transform_classes=[Standardize],
        name="TwoScaleRBF",
    )
    generator_kwargs: dict[str, Any] = {
        # One GP per metric (a ModelListGP): docs/method.md §5, and faster to fit than a batched
        # multi-output GP, whose per-output L-BFGS-B path costs ~3x more in BoTorch 0.18.
        "surrogate_spec": SurrogateSpec(model_configs=[model_config], allow_batched_models=False),
        "botorch_acqf_class": qLogNoisyExpectedImprovement,
        # Inputs: Ax's UnitX maps the box to [0, 1]^3 before the model and the acquisition
        # optimiser see it (in raw units, 1e3..2.5e6, L-BFGS-B crawls: 3 s per proposal).
        # Outputs: Ax's default Y transforms (Winsorize, BilogY, StandardizeY) are left out
        # so the model, its data and the samples F sees are in raw units; the GP's own
        # Standardize does the z-scoring.
        "transforms": list(Cont_X_trans),
    }
    if mode == "fused":
        generator_kwargs["acquisition_class"] = FusedFitnessAcquisition
        generator_kwargs["acquisition_options"] = {
            "td_s": float(td_s),
            "vib_range": None if vib_range is None else [float(x) for x in vib_range],
        }
        if cycle_time_prior is not None:
            generator_kwargs["acquisition_options"]["cycle_time_prior"] = (
                cycle_time_prior.as_options()
            )
            generator_kwargs["acquisition_options"]["bounds"] = [
                [float(x) for x in row] for row in (box if box is not None else [])
            ]
    else:
        generator_kwargs["acquisition_class"] = Acquisition
    return GenerationNode(
        name="BoTorch",
        generator_specs=[
            GeneratorSpec(
                generator_enum=Generators.BOTORCH_MODULAR,
                generator_kwargs=generator_kwargs,
                generator_gen_kwargs={
                    "model_gen_options": {
                        "optimizer_kwargs": {
                            "num_restarts": NUM_RESTARTS,
                            "raw_samples": RAW_SAMPLES,
                            "options": {"maxiter": MAXITER, "maxls": MAXLS},
                            # F jumps at T = Td, so L-BFGS-B line searches often end
                            # "ABNORMAL"; the best point found is still returned, and a
                            # retry from fresh starts would only double the time.
                            "retry_on_optimization_warning": False,
                        }
                    }
                },
            )
        ],
        should_deduplicate=True,
    )


def _sobol_node(n_sobol: int, seed: int) -> GenerationNode:
    """``n_sobol`` seeded Sobol trials; FAILED/ABANDONED ones are replaced."""
    skipped = [TrialStatus.FAILED, TrialStatus.ABANDONED]
    return GenerationNode(
        name="Sobol",
        generator_specs=[
            GeneratorSpec(generator_enum=Generators.SOBOL, generator_kwargs={"seed": seed})
        ],
        transition_criteria=[
            MinTrials(
                threshold=n_sobol,
                transition_to="BoTorch",
                use_all_trials_in_exp=True,
                not_in_statuses=skipped,
            ),
            MinTrials(
                threshold=MIN_OBSERVED,
                transition_to="BoTorch",
                use_all_trials_in_exp=True,
                only_in_statuses=[TrialStatus.COMPLETED],
                count_only_trials_with_data=True,
            ),
        ],
        pausing_criteria=[
            MaxTrialsAwaitingData(
                threshold=n_sobol, not_in_statuses=skipped, use_all_trials_in_exp=True
            )
        ],
        should_deduplicate=True,
    )


def make_client(
    search: Mapping[str, Sequence[float]],
    td_s: float,
    *,
    mode: str = "fused",
    n_sobol: int = N_SOBOL,
    seed: int = 0,
    vib_range: Sequence[float] | None = None,
    cycle_time_prior: CycleTimePrior | None = None,
) -> Client:
    """A configured Ax ``Client`` for one campaign.

    Parameters
    ----------
    search : mapping
        The search box ``{"v": (lo, hi), "a": (lo, hi), "j": (lo, hi)}``, mm/s, mm/s², mm/s³
        (the config's ``[search]`` table).
    td_s : float
        Required cycle time ``Td``, s (``[objective] cycle_time_max_s``).
    mode : {"fused", "constrained"}, default "fused"
        Acquisition: qLogNEI on the fused fitness ``−F``, or on ``−vibration`` with the
        outcome constraint ``cycle_time <= Td``.
    n_sobol : int, default :data:`N_SOBOL`
        Space-filling initial trials (>= 2).
    seed : int, default 0
        Seeds the Sobol sequence and every BoTorch proposal (stored in the snapshot).
    vib_range : (float, float), optional
        Fixed vibration normalisation range of ``F``, m/s² (fused mode). Default: the
        observed range at each proposal, widened (see
        :data:`agent.fused_acquisition.VIB_RANGE_PAD`).
    cycle_time_prior : CycleTimePrior, optional
        Analytic cycle time used as the cycle-time GP's prior mean (fused mode only; Ax then
        stores the residual ``T − T_model``). Default: none, the published surrogate.

    Returns
    -------
    ax.api.Client
    """
    register_with_ax()
    _check_options(mode, td_s, n_sobol)
    if cycle_time_prior is not None and mode != "fused":
        raise ValueError(f"a cycle-time prior needs mode 'fused', got mode {mode!r}")
    box = search_bounds(search)
    client = Client(random_seed=seed)
    client.configure_experiment(
        parameters=[
            RangeParameterConfig(
                name=name, parameter_type="float", bounds=(float(box[0, d]), float(box[1, d]))
            )
            for d, name in enumerate(INPUTS)
        ],
        name="quietframe",
    )
    client.configure_optimization(
        objective=f"-{VIBRATION}", outcome_constraints=[f"{CYCLE_TIME} <= {float(td_s)!r}"]
    )
    client.set_generation_strategy(
        GenerationStrategy(
            name=f"Sobol+BoTorch:{mode}",
            nodes=[
                _sobol_node(n_sobol, seed),
                _botorch_node(mode, td_s, vib_range, cycle_time_prior, box.tolist()),
            ],
        )
    )
    client._experiment._properties[_PROPERTIES_KEY] = {
        "seed": int(seed),
        "mode": mode,
        "td_s": float(td_s),
        "n_sobol": int(n_sobol),
        "cycle_time_prior": None if cycle_time_prior is None else cycle_time_prior.as_options(),
    }
    return client


def campaign_settings(client: Client) -> dict[str, Any]:
    """The plain settings :func:`make_client` stored: ``{"seed", "mode", "td_s", "n_sobol",
    "cycle_time_prior"}`` (the last ``None`` or ``{"stroke_mm", "dwell_s"}``; ``None`` for
    snapshots written before it existed)."""
    settings = client._experiment._properties.get(_PROPERTIES_KEY)
    if settings is None:
        raise ValueError("this Ax client was not made by agent.acquisition.make_client")
    return {"cycle_time_prior": None, **settings}


def _prior_of(client: Client) -> CycleTimePrior | None:
    options = campaign_settings(client)["cycle_time_prior"]
    return None if options is None else CycleTimePrior.from_options(options)


def _prior_at(client: Client, prior: CycleTimePrior, trial_index: int) -> float:
    """``T_model`` (s) at the parameters of one trial."""
    params = client._experiment.trials[trial_index].arm.parameters  # type: ignore[attr-defined]
    return float(prior([[float(params[name]) for name in INPUTS]])[0])


# ---------------------------------------------------------------- conduct
def propose(client: Client, q: int = 1) -> dict[int, dict[str, float]]:
    """Ask Ax for up to ``q`` new trials (marked RUNNING in the client).

    The random seed of each generation call is ``seed + number of trials so far``, so a state
    and its reloaded snapshot propose the same candidates. Ax stops a multi-trial call at a
    Sobol -> BoTorch transition; this function asks again until it has ``q`` trials or Ax
    cannot generate more before data arrive (pending trials count as ``X_pending``).

    Returns
    -------
    dict
        ``{trial_index: {"v": mm/s, "a": mm/s², "j": mm/s³}}`` with at most ``q`` entries;
        empty when nothing can be proposed until running trials complete (e.g. all
        ``n_sobol`` initial trials are out and fewer than :data:`MIN_OBSERVED` completed).
    """
    register_with_ax()
    if not (isinstance(q, int) and q >= 1):
        raise ValueError(f"q must be a positive integer, got {q!r}")
    seed = campaign_settings(client)["seed"]
    trials: dict[int, dict[str, float]] = {}
    while len(trials) < q:
        client._random_seed = seed + len(client._experiment.trials)
        try:
            with torch_threads():  # see agent.surrogate.TORCH_THREADS
                new = client.get_next_trials(max_trials=q - len(trials))
        except (DataRequiredError, MaxParallelismReachedException):
            break
        if not new:
            break
        for index, params in new.items():
            trials[int(index)] = {name: float(params[name]) for name in INPUTS}
    return trials


def complete(
    client: Client,
    trial_index: int,
    mean: Mapping[str, float],
    sem: Mapping[str, float] | None = None,
) -> None:
    """Complete a trial with the repeats' mean and standard error of both metrics.

    Parameters
    ----------
    mean : mapping
        ``{"cycle_time": s, "vibration": m/s²}``, finite.
    sem : mapping, optional
        Standard errors of those means, same keys, finite and >= 0; ``None`` when there is a
        single repeat (the GPs then learn their noise). Be consistent over a campaign.

    With a cycle-time prior the client stores ``cycle_time − T_model(params)`` (same SEM).
    """
    prior = _prior_of(client)
    raw: dict[str, float | tuple[float, float]] = {}
    for name in METRICS:
        value = _finite(mean, name, "mean")
        if name == CYCLE_TIME and prior is not None:
            value -= _prior_at(client, prior, trial_index)
        if sem is None:
            raw[name] = value
        else:
            error = _finite(sem, name, "sem")
            if error < 0:
                raise ValueError(f"sem[{name!r}] must be >= 0, got {error!r}")
            raw[name] = (value, error)
    client.complete_trial(trial_index=trial_index, raw_data=raw)


def _finite(values: Mapping[str, float], name: str, what: str) -> float:
    if name not in values:
        raise ValueError(f"{what} must have the keys {METRICS}, got {sorted(values)}")
    value = float(values[name])
    if value != value or value in (float("inf"), float("-inf")):
        raise ValueError(f"{what}[{name!r}] must be finite, got {values[name]!r}")
    return value


def mark_failed(client: Client, trial_index: int, reason: str) -> None:
    """Mark a trial FAILED: not pending, its point may be proposed again."""
    client.mark_trial_failed(trial_index=trial_index, failed_reason=reason)


def mark_abandoned(client: Client, trial_index: int) -> None:
    """Mark a trial ABANDONED: it stays pending in Ax and its point is never proposed again."""
    client.mark_trial_abandoned(trial_index=trial_index)


def trial_statuses(client: Client) -> dict[int, str]:
    """``{trial_index: status}`` with status one of "running", "completed", "failed",
    "abandoned" (lower-case Ax names; e.g. to check the ledger against the snapshot)."""
    return {int(i): t.status.name.lower() for i, t in client._experiment.trials.items()}


def observations(client: Client) -> dict[int, dict[str, tuple[float, float]]]:
    """Completed data ``{trial_index: {metric: (mean, sem)}}`` (sem NaN when not given),
    raw units (a cycle-time prior's ``T_model`` added back)."""
    prior = _prior_of(client)
    df = client._experiment.lookup_data().df
    out: dict[int, dict[str, tuple[float, float]]] = {}
    for row in df.itertuples():
        index, name, mean = int(row.trial_index), str(row.metric_name), float(row.mean)
        if name == CYCLE_TIME and prior is not None:
            mean += _prior_at(client, prior, index)
        out.setdefault(index, {})[name] = (mean, float(row.sem))
    return out


# ---------------------------------------------------------------- save / load
def snapshot(client: Client) -> dict[str, Any]:
    """The client as a JSON-safe dict (Ax's own snapshot format; what
    ``Client.save_to_json_file`` writes)."""
    register_with_ax()
    return json.loads(json.dumps(client._to_json_snapshot()))


def restore(data: Mapping[str, Any]) -> Client:
    """A client from :func:`snapshot` output, with its random seed re-applied.

    ``data`` is not modified (Ax's decoder pops keys from what it is given, so it gets a copy).
    """
    register_with_ax()
    client = Client._from_json_snapshot(snapshot=json.loads(json.dumps(data)))
    client._random_seed = campaign_settings(client)["seed"]
    return client


def save_client(client: Client, path: str | os.PathLike[str]) -> None:
    """Write the snapshot to ``path`` atomically (temporary file, fsync, rename)."""
    atomic_write_bytes(Path(path), json.dumps(snapshot(client)).encode("utf-8"))


def load_client(path: str | os.PathLike[str]) -> Client:
    """Read a snapshot written by :func:`save_client` or ``Client.save_to_json_file``."""
    register_with_ax()
    client = Client.load_from_json_file(filepath=str(path))
    client._random_seed = campaign_settings(client)["seed"]
    return client
