"""Choosing the next trials with Ax: Sobol start, then BO on the two-kernel GPs (docs/method.md §5-6).

Reference: docs/method.md §5 (surrogates), §6 (fused fitness) and "What this project changes";
Ax 1.3.1 ``ax.api.Client``.

This is the campaign's front door to Ax: plain data in and out (dicts of floats, ints,
strings), the :class:`AxCampaign` kept as an opaque handle. Ax is used through its public API
only (``Client`` to configure, generate, attach, complete and mark trials; the
``GenerationStrategy`` and ``Experiment`` objects' public attributes to read them). A campaign
loop reads::

    ax = make_client(config["search"], td_s=0.8, mode="fused", n_sobol=5, seed=0)
    while ...:
        for index, params in propose(ax, q=1).items():        # {"v": mm/s, "a": ..., "j": ...}
            ...run the trial...
            complete(ax, index, mean={"cycle_time": T, "vibration": A},
                     sem={"cycle_time": sT, "vibration": sA})

Nothing of Ax is saved: the campaign's ledger is the record, and on resume the experiment is
rebuilt from it (:meth:`agent.ax_engine.Optimizer.rebuild`): a fresh client whose Sobol node
starts at the position the ledger's Sobol trials reached (``sobol_drawn``), every ledger
trial attached under its old index and given its old outcome. Ax's BoTorch node keeps no
state between proposals (it refits at each), so the rebuilt experiment proposes what the
uninterrupted one would have.

Generation strategy: ``n_sobol`` scrambled-Sobol trials (seeded), then a BoTorch node whose
surrogate is one ``SingleTaskGP`` per metric with :class:`~agent.model.kernels.TwoScaleRBFKernel`,
inputs mapped to the unit cube over the box (Ax's ``UnitX``) and ``Standardize`` outputs (the
recipe of :func:`agent.model.surrogate.build_gp`), refitted by maximum marginal likelihood at every
proposal.
Two acquisition modes, both ``qLogNoisyExpectedImprovement``:

* ``"fused"`` (default): on ``−F`` with ``F`` = :func:`objectives.fitness.fused_fitness` of
  joint posterior samples of (cycle time, vibration), via
  :class:`agent.model.acquisition.FusedFitnessAcquisition`;
* ``"constrained"``: minimise vibration with the Ax outcome constraint ``cycle_time <= Td``.

The experiment always carries the optimization config "minimise ``vibration`` subject to
``cycle_time <= Td``"; the modes differ only in the acquisition.

Cycle-time prior (``cycle_time_prior``, ``[campaign] surrogate = "cycle_time"``; fused mode
only; :mod:`agent.model.priors`, docs/method.md §1): the ``cycle_time`` metric stored in Ax is the
residual ``T − T_model(x)``. :func:`complete` subtracts ``T_model`` of the trial's
parameters, :func:`observations` adds it back, the fused objective adds it to every
posterior sample (the prior's two floats and the search box reach it through the node's
``acquisition_options``). Ax's own best-point logic (unused by quietframe) would see residuals.

Ax pitfalls (1.3.1, read in its source and checked in ``tests/agent``):

* :func:`register_with_ax` must run in every process before the BoTorch node builds its
  kernel (Ax looks the kernel's argument parser up in a registry that lives in memory);
  :func:`make_client` calls it.
* The random seed of each generation call is ``seed + number of trials so far``
  (:func:`propose` sets it around ``get_next_trials``; the ``Client`` itself gets none), so
  a rebuilt experiment proposes what the live one would have.
* After a rebuild the next BoTorch candidate agrees to ~1e-9 relative, not bit for bit;
  compare with a tolerance.
* Ax's BoTorch defaults do not fit this problem: its ``MBM_X_trans`` leaves the inputs in
  raw units (1e3..2.5e6) for the acquisition optimiser, which then crawls, so the node uses
  ``Cont_X_trans`` (``UnitX``); its ``Y_trans`` would hand the objective standardised,
  winsorised outcomes and Ax passes ``outcome_transform=None`` to the model unless told
  otherwise, so the node drops ``Y_trans`` and gives each GP a ``Standardize``.
* Trials left RUNNING count as pending (a BoTorch proposal treats them as ``X_pending``; the
  Sobol node counts them against its budget). A trial interrupted by a crash can simply be
  re-run with the same parameters and completed under the same index.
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

import math
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from ax.adapter.registry import Cont_X_trans, Generators
from ax.api import Client, RangeParameterConfig
from ax.core.experiment import Experiment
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
from ax.utils.common.random import with_rng_seed
from botorch.acquisition.logei import qLogNoisyExpectedImprovement
from botorch.models import SingleTaskGP
from botorch.models.model import Model
from botorch.models.transforms.outcome import Standardize
from botorch.utils.datasets import SupervisedDataset

from agent.config import Config
from agent.model.acquisition import CYCLE_TIME, VIBRATION, FusedFitnessAcquisition
from agent.model.kernels import TwoScaleRBFKernel
from agent.model.priors import CycleTimePrior, cycle_time_prior_for
from agent.model.surrogate import INPUTS, search_bounds, torch_threads
from agent.state import StateError, Trial, TrialKind

MODES = ("fused", "constrained")
METRICS = (CYCLE_TIME, VIBRATION)  # s, m/s²
N_SOBOL_TRIALS = 3  # default initial trials, as agent.config's default (chosen by the benchmark)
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

    Adds :class:`~agent.model.kernels.TwoScaleRBFKernel` and
    :class:`~agent.model.acquisition.FusedFitnessAcquisition` to
    ``ax.storage.botorch_modular_registry`` (JSON encoding/decoding by class name) and an
    argument parser for the kernel to Ax's ``covar_module_argparse``. The parser is needed
    to build the BoTorch node's kernel; the registries let ``Client.save_to_json_file`` write
    a client out (quietframe itself never does: the ledger is its record).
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


def _sobol_node(n_sobol: int, seed: int, drawn: int = 0) -> GenerationNode:
    """``n_sobol`` seeded Sobol trials; FAILED/ABANDONED ones are replaced.

    ``drawn`` points of the sequence are skipped (Ax's ``init_position``): those the ledger's
    Sobol trials already took, so a rebuilt experiment goes on where the sequence stopped."""
    skipped = [TrialStatus.FAILED, TrialStatus.ABANDONED]
    return GenerationNode(
        name="Sobol",
        generator_specs=[
            GeneratorSpec(generator_enum=Generators.SOBOL,
                          generator_kwargs={"seed": seed, "init_position": drawn})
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


class AxCampaign:
    """One campaign's Ax ``Client``, its generation strategy and the plain settings
    :func:`make_client` built them from (an opaque handle: pass it to this module's functions).

    Attributes
    ----------
    client : ax.api.Client
    strategy : ax.generation_strategy.generation_strategy.GenerationStrategy
        The Sobol -> BoTorch strategy set on ``client``.
    settings : dict
        ``{"seed", "mode", "td_s", "n_sobol", "cycle_time_prior"}``, the last ``None`` or
        ``{"stroke_mm", "dwell_s"}``.
    """

    def __init__(self, client: Client, strategy: GenerationStrategy, settings: dict[str, Any]) -> None:
        self.client = client
        self.strategy = strategy
        self.settings = settings

    @property
    def experiment(self) -> Experiment:
        """The Ax experiment (the strategy's, i.e. the client's), read-only use."""
        return self.strategy.experiment


def make_client(
    search: Mapping[str, Sequence[float]],
    td_s: float,
    *,
    mode: str = "fused",
    n_sobol: int = N_SOBOL_TRIALS,
    seed: int = 0,
    vib_range: Sequence[float] | None = None,
    cycle_time_prior: CycleTimePrior | None = None,
    sobol_drawn: int = 0,
) -> AxCampaign:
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
    n_sobol : int, default :data:`N_SOBOL_TRIALS`
        Space-filling initial trials (>= 2).
    seed : int, default 0
        Seeds the Sobol sequence and every BoTorch proposal.
    vib_range : (float, float), optional
        Fixed vibration normalisation range of ``F``, m/s² (fused mode). Default: the
        observed range at each proposal, widened (see
        :data:`agent.model.acquisition.VIB_RANGE_PAD`).
    cycle_time_prior : CycleTimePrior, optional
        Analytic cycle time used as the cycle-time GP's prior mean (fused mode only; Ax then
        stores the residual ``T − T_model``). Default: none, the published surrogate.
    sobol_drawn : int, default 0
        Points of the Sobol sequence already used by earlier trials (a rebuild from a ledger
        passes the number of its Sobol trials); the next Sobol trial is the one after them.

    Returns
    -------
    AxCampaign
    """
    register_with_ax()
    _check_options(mode, td_s, n_sobol)
    if cycle_time_prior is not None and mode != "fused":
        raise ValueError(f"a cycle-time prior needs mode 'fused', got mode {mode!r}")
    if not (isinstance(sobol_drawn, int) and sobol_drawn >= 0):
        raise ValueError(f"sobol_drawn must be an integer >= 0, got {sobol_drawn!r}")
    box = search_bounds(search)
    client = Client()  # no seed of its own: propose() seeds every generation call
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
    strategy = GenerationStrategy(
        name=f"Sobol+BoTorch:{mode}",
        nodes=[
            _sobol_node(n_sobol, seed, sobol_drawn),
            _botorch_node(mode, td_s, vib_range, cycle_time_prior, box.tolist()),
        ],
    )
    client.set_generation_strategy(strategy)
    settings = {
        "seed": int(seed),
        "mode": mode,
        "td_s": float(td_s),
        "n_sobol": int(n_sobol),
        "cycle_time_prior": None if cycle_time_prior is None else cycle_time_prior.as_options(),
    }
    return AxCampaign(client, strategy, settings)


def campaign_settings(ax: AxCampaign) -> dict[str, Any]:
    """The plain settings :func:`make_client` was given: ``{"seed", "mode", "td_s", "n_sobol",
    "cycle_time_prior"}`` (the last ``None`` or ``{"stroke_mm", "dwell_s"}``)."""
    return dict(ax.settings)


def _prior_of(ax: AxCampaign) -> CycleTimePrior | None:
    options = ax.settings["cycle_time_prior"]
    return None if options is None else CycleTimePrior.from_options(options)


def _prior_at(ax: AxCampaign, prior: CycleTimePrior, trial_index: int) -> float:
    """``T_model`` (s) at the parameters of one trial."""
    params = parameters(ax, trial_index)
    return float(prior([[params[name] for name in INPUTS]])[0])


# ---------------------------------------------------------------- conduct
def propose(ax: AxCampaign, q: int = 1) -> dict[int, dict[str, float]]:
    """Ask Ax for up to ``q`` new trials (marked RUNNING in the client).

    The random seed of each generation call is ``seed + number of trials so far``, so a live
    experiment and one rebuilt from the ledger propose the same candidates. Ax stops a
    multi-trial call at a Sobol -> BoTorch transition; this function asks again until it has
    ``q`` trials or Ax cannot generate more before data arrive (pending trials count as
    ``X_pending``).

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
    seed = ax.settings["seed"]
    trials: dict[int, dict[str, float]] = {}
    while len(trials) < q:
        try:
            # see agent.model.surrogate.TORCH_THREADS
            with torch_threads(), with_rng_seed(seed=seed + len(ax.experiment.trials)):
                new = ax.client.get_next_trials(max_trials=q - len(trials))
        except (DataRequiredError, MaxParallelismReachedException):
            break
        if not new:
            break
        for index, params in new.items():
            trials[int(index)] = {name: float(params[name]) for name in INPUTS}
    return trials


def attach(ax: AxCampaign, params: Mapping[str, float]) -> int:
    """Add a trial chosen outside Ax (RUNNING); returns its index."""
    return int(ax.client.attach_trial(parameters={name: float(params[name]) for name in INPUTS}))


def complete(
    ax: AxCampaign,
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
    prior = _prior_of(ax)
    raw: dict[str, float | tuple[float, float]] = {}
    for name in METRICS:
        value = _finite(mean, name, "mean")
        if name == CYCLE_TIME and prior is not None:
            value -= _prior_at(ax, prior, trial_index)
        if sem is None:
            raw[name] = value
        else:
            error = _finite(sem, name, "sem")
            if error < 0:
                raise ValueError(f"sem[{name!r}] must be >= 0, got {error!r}")
            raw[name] = (value, error)
    ax.client.complete_trial(trial_index=trial_index, raw_data=raw)


def _finite(values: Mapping[str, float], name: str, what: str) -> float:
    if name not in values:
        raise ValueError(f"{what} must have the keys {METRICS}, got {sorted(values)}")
    value = float(values[name])
    if not math.isfinite(value):
        raise ValueError(f"{what}[{name!r}] must be finite, got {values[name]!r}")
    return value


def mark_failed(ax: AxCampaign, trial_index: int, reason: str) -> None:
    """Mark a trial FAILED: not pending, its point may be proposed again."""
    ax.client.mark_trial_failed(trial_index=trial_index, failed_reason=reason)


def mark_abandoned(ax: AxCampaign, trial_index: int) -> None:
    """Mark a trial ABANDONED: it stays pending in Ax and its point is never proposed again."""
    ax.client.mark_trial_abandoned(trial_index=trial_index)


# ---------------------------------------------------------------- read
def parameters(ax: AxCampaign, trial_index: int) -> dict[str, float]:
    """``{"v": mm/s, "a": mm/s², "j": mm/s³}`` of one trial."""
    arm = ax.experiment.trials[trial_index].arms[0]
    return {name: float(arm.parameters[name]) for name in INPUTS}


def generation_node(ax: AxCampaign, trial_index: int) -> str | None:
    """The name of the node that generated a trial (``"Sobol"`` or ``"BoTorch"``); ``None``
    for a trial attached from outside Ax."""
    summary = ax.client.summarize(trial_indices=[trial_index])
    if "generation_node" not in summary.columns:
        return None
    node = summary["generation_node"].iloc[0]
    return None if node is None or node != node else str(node)  # NaN: no node


def acquisition_value(ax: AxCampaign, trial_index: int) -> float | None:
    """The acquisition value Ax reported when it generated a trial (log-EI for qLogNEI), or
    ``None`` (a Sobol or attached trial). For a batch (``q > 1``) it is the joint value of the
    batch's points."""
    runs = ax.experiment.trials[trial_index].generator_runs
    value = (runs[0].gen_metadata or {}).get("expected_acquisition_value") if runs else None
    if isinstance(value, list):  # one value per batch in some Ax paths
        value = value[0] if value else None
    return None if value is None else float(value)


def trial_statuses(ax: AxCampaign) -> dict[int, str]:
    """``{trial_index: status}`` with status one of "running", "completed", "failed",
    "abandoned" (lower-case Ax names; e.g. to check the ledger against Ax)."""
    return {int(i): t.status.name.lower() for i, t in ax.experiment.trials.items()}


def observations(ax: AxCampaign) -> dict[int, dict[str, tuple[float, float]]]:
    """Completed data ``{trial_index: {metric: (mean, sem)}}`` (sem NaN when not given),
    raw units (a cycle-time prior's ``T_model`` added back)."""
    prior = _prior_of(ax)
    df = ax.experiment.lookup_data().df
    out: dict[int, dict[str, tuple[float, float]]] = {}
    for row in df.itertuples():
        index, name, mean = int(row.trial_index), str(row.metric_name), float(row.mean)
        if name == CYCLE_TIME and prior is not None:
            mean += _prior_at(ax, prior, index)
        out.setdefault(index, {})[name] = (mean, float(row.sem))
    return out


# ---------------------------------------------------------------- the campaign's handle
# Ledger feature name -> Ax metric name.
METRIC_OF_FEATURE = {"cycle_time_s": "cycle_time", "vibration": "vibration"}


class Optimizer:
    """An :class:`agent.AxCampaign` made by :func:`~agent.ax_engine.make_client`,
    held for one campaign."""

    def __init__(self, ax: AxCampaign) -> None:
        self.ax = ax

    @classmethod
    def new(cls, config: Config, *, sobol_drawn: int = 0) -> Optimizer:
        """A fresh experiment for ``config`` whose Sobol sequence starts after ``sobol_drawn``
        points."""
        campaign = config.campaign
        return cls(make_client(
            config.search.bounds(), config.objective.cycle_time_max_s, mode=campaign.acquisition,
            n_sobol=campaign.initial_trials, seed=campaign.seed,
            cycle_time_prior=cycle_time_prior_for(config), sobol_drawn=sobol_drawn))

    @classmethod
    def rebuild(cls, config: Config, trials: Sequence[Trial]) -> Optimizer:
        """The experiment of a ledger: each trial attached under its ``ax_index`` with its outcome.

        Ledger -> Ax: ``completed`` is completed with its mean and SEM; ``failed`` is FAILED,
        except a candidate refused before any attempt (outside the safety envelope), which is
        ABANDONED so that it is never proposed again; ``abandoned`` (Ctrl-C) is FAILED (Ax may
        propose the point again); ``running`` stays RUNNING (re-run on resume). The Sobol node
        goes on after the ledger's ``initial`` trials.

        Raises
        ------
        StateError
            The ledger's Ax indices are not 0, 1, 2, ... in ledger order (a hand-edited file).
        """
        rows = [t for t in trials if t.ax_index is not None]
        optimizer = cls.new(config, sobol_drawn=sum(t.kind == "initial" for t in rows))
        for trial in rows:
            index = optimizer.attach(trial.params)
            if index != trial.ax_index:
                raise StateError(f"ledger trial {trial.index} has Ax index {trial.ax_index}, expected "
                                 f"{index} (the ledger's Ax indices must count up from 0)")
            if trial.status == "completed":
                optimizer.complete(index, trial.mean, trial.sem)
            elif trial.status == "failed" and not trial.attempts:
                optimizer.abandon(index)
            elif trial.status != "running":
                optimizer.fail(index, trial.error or trial.status)
        return optimizer

    def propose(self, q: int) -> list[tuple[int, dict[str, float]]]:
        return sorted(propose(self.ax, q).items())

    def kind_of(self, ax_index: int) -> TrialKind:
        """``"initial"`` for a space-filling (Sobol) trial, ``"model"`` for a BoTorch one."""
        node = generation_node(self.ax, ax_index) or ""
        return "initial" if node.lower().startswith("sobol") else "model"

    def expected_improvement(self, ax_index: int) -> float | None:
        """The acquisition value Ax reported for a model-based trial (log-EI made EI), else None.

        For a batch (``q > 1``) it is the joint value of the batch's points."""
        value = acquisition_value(self.ax, ax_index)
        return None if value is None else math.exp(value)

    def complete(self, ax_index: int, mean: Mapping[str, float], sem: Mapping[str, float]) -> None:
        complete(
            self.ax, ax_index,
            mean={METRIC_OF_FEATURE[k]: v for k, v in mean.items()},
            sem={METRIC_OF_FEATURE[k]: v for k, v in sem.items()},
        )

    def attach(self, params: Mapping[str, float]) -> int:
        """Add a trial chosen outside Ax (a physics proposal, a grid point, the GA's
        confirmation point); returns its index."""
        return attach(self.ax, params)

    def fail(self, ax_index: int, reason: str) -> None:
        mark_failed(self.ax, ax_index, reason)

    def abandon(self, ax_index: int) -> None:
        mark_abandoned(self.ax, ax_index)
