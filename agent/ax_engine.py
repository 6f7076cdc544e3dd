"""The campaign's Ax experiment, through Ax's public API: the Sobol start and the record of every trial.

Reference: Ax 1.3.1 ``ax.api.Client``.

Ax is the experiment's engine: it draws the space-filling initial trials (scrambled Sobol,
seeded) and holds every trial of the campaign — Sobol, grid, model and confirmation
trials alike — with its status and data. The model-based proposals are not Ax's: they come
from :mod:`agent.model.acquisition` on the campaign's surrogate and are attached here
(``attach_trial``), so Ax only records them. Plain data in and out (dicts of floats, ints,
strings); the :class:`AxCampaign` is an opaque handle. Ax is used through its public API only
(``Client`` to configure, generate, attach, complete and mark trials; the
``GenerationStrategy`` and ``Experiment`` objects' public attributes to read them)::

    ax = make_client(config["search"], td_s=0.8, seed=0)
    for index, params in propose(ax, q=3).items():        # {"v": mm/s, "a": ..., "j": ...}
        ...run the trial...
        complete(ax, index, mean={"cycle_time": T, "vibration": A},
                 sem={"cycle_time": sT, "vibration": sA})

Nothing of Ax is saved: the campaign's ledger is the record, and on resume the experiment is
rebuilt from it (:meth:`Optimizer.rebuild`): a fresh client whose Sobol sequence starts at the
position the ledger's Sobol trials reached (``sobol_drawn``), every ledger trial attached
under its old index and given its old outcome.

The experiment carries the optimization config "minimise ``vibration`` subject to
``cycle_time <= Td``", so that Ax's own views of it (``Client.summarize``, its best-point
logic, unused by quietframe) mean what the campaign means.

Ax pitfalls (1.3.1, read in its source and checked in ``tests/agent``):

* The Sobol node has no transition criteria: it generates as many trials as it is asked for,
  so the caller sizes the Sobol start (the campaign asks for ``initial_trials`` minus the
  completed ones).
* ABANDONED trials are never proposed again (:func:`mark_abandoned`); FAILED trials' points
  may be (:func:`mark_failed`).
* Report the SEM consistently per metric: always ``(mean, sem)`` for both metrics, or always
  ``sem=None``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from ax.adapter.registry import Generators
from ax.api import Client, RangeParameterConfig
from ax.core.data import Data
from ax.core.evaluations_to_data import raw_evaluations_to_data
from ax.core.experiment import Experiment
from ax.generation_strategy.generation_node import GenerationNode
from ax.generation_strategy.generation_strategy import GenerationStrategy
from ax.generation_strategy.generator_spec import GeneratorSpec

from agent.config import Config
from agent.model.surrogate import INPUTS, OUTPUTS, search_bounds
from agent.state import StateError, Trial

CYCLE_TIME, VIBRATION = OUTPUTS  # Ax metric names: s, m/s²
METRICS = OUTPUTS
# Ledger feature name -> Ax metric name.
METRIC_OF_FEATURE = {"cycle_time_s": CYCLE_TIME, "vibration": VIBRATION}


def _sobol_node(seed: int, drawn: int = 0) -> GenerationNode:
    """Seeded scrambled Sobol trials, as many as asked for (no transition criteria).

    ``drawn`` points of the sequence are skipped (Ax's ``init_position``): those the ledger's
    Sobol trials already took, so a rebuilt experiment goes on where the sequence stopped."""
    return GenerationNode(
        name="Sobol",
        generator_specs=[
            GeneratorSpec(generator_enum=Generators.SOBOL,
                          generator_kwargs={"seed": seed, "init_position": drawn})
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
        The Sobol strategy set on ``client``.
    settings : dict
        ``{"seed", "td_s"}``.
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
    search: Mapping[str, Sequence[float]], td_s: float, *, seed: int = 0, sobol_drawn: int = 0
) -> AxCampaign:
    """A configured Ax ``Client`` for one campaign.

    Parameters
    ----------
    search : mapping
        The search box ``{"v": (lo, hi), "a": (lo, hi), "j": (lo, hi)}``, mm/s, mm/s², mm/s³
        (the config's ``[search]`` table).
    td_s : float
        Required cycle time ``Td``, s (``[objective] cycle_time_max_s``).
    seed : int, default 0
        Seeds the Sobol sequence.
    sobol_drawn : int, default 0
        Points of the Sobol sequence already used by earlier trials (a rebuild from a ledger
        passes the number of its Sobol trials); the next Sobol trial is the one after them.

    Returns
    -------
    AxCampaign
    """
    if not (isinstance(td_s, int | float) and td_s > 0):
        raise ValueError(f"td_s must be a positive number of seconds, got {td_s!r}")
    if not (isinstance(sobol_drawn, int) and sobol_drawn >= 0):
        raise ValueError(f"sobol_drawn must be an integer >= 0, got {sobol_drawn!r}")
    box = search_bounds(search)
    client = Client()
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
    strategy = GenerationStrategy(name="Sobol", nodes=[_sobol_node(seed, sobol_drawn)])
    client.set_generation_strategy(strategy)
    return AxCampaign(client, strategy, {"seed": int(seed), "td_s": float(td_s)})


def campaign_settings(ax: AxCampaign) -> dict[str, Any]:
    """The plain settings :func:`make_client` was given: ``{"seed", "td_s"}``."""
    return dict(ax.settings)


# ---------------------------------------------------------------- conduct
def propose(ax: AxCampaign, q: int = 1) -> dict[int, dict[str, float]]:
    """``q`` new Sobol trials (RUNNING in the client).

    Returns
    -------
    dict
        ``{trial_index: {"v": mm/s, "a": mm/s², "j": mm/s³}}``, ``q`` entries.
    """
    if not (isinstance(q, int) and q >= 1):
        raise ValueError(f"q must be a positive integer, got {q!r}")
    new = ax.client.get_next_trials(max_trials=q)
    return {int(index): {name: float(params[name]) for name in INPUTS} for index, params in new.items()}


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
        single repeat. Be consistent over a campaign.
    """
    ax.client.complete_trial(trial_index=trial_index, raw_data=_raw_outcome(mean, sem))


def complete_many(
    ax: AxCampaign,
    outcomes: Mapping[int, tuple[Mapping[str, float], Mapping[str, float] | None]],
) -> None:
    """Complete many RUNNING trials at once: ``{trial_index: (mean, sem)}``, each as :func:`complete`.

    All their data go into the experiment in one ``Experiment.attach_data`` call, then each
    trial is marked completed: ``Client.complete_trial`` re-combines Ax's whole data table at
    every call, so completing ``n`` trials one by one takes time in ``n²`` (a rebuild from a
    long ledger).
    """
    if not outcomes:
        return
    signatures = {name: metric.signature for name, metric in ax.experiment.metrics.items()}
    trials = ax.experiment.trials
    data = Data.from_multiple_data(
        raw_evaluations_to_data({trials[index].arms[0].name: _raw_outcome(mean, sem)}, signatures, index)
        for index, (mean, sem) in outcomes.items())
    ax.experiment.attach_data(data)
    for index in outcomes:
        trials[index].mark_completed()


def _raw_outcome(
    mean: Mapping[str, float], sem: Mapping[str, float] | None
) -> dict[str, float | tuple[float, float]]:
    """Ax's raw outcome of one trial, the inputs checked (see :func:`complete`)."""
    raw: dict[str, float | tuple[float, float]] = {}
    for name in METRICS:
        value = _finite(mean, name, "mean")
        if sem is None:
            raw[name] = value
        else:
            error = _finite(sem, name, "sem")
            if error < 0:
                raise ValueError(f"sem[{name!r}] must be >= 0, got {error!r}")
            raw[name] = (value, error)
    return raw


def _finite(values: Mapping[str, float], name: str, what: str) -> float:
    if name not in values:
        raise ValueError(f"{what} must have the keys {METRICS}, got {sorted(values)}")
    value = float(values[name])
    if not math.isfinite(value):
        raise ValueError(f"{what}[{name!r}] must be finite, got {values[name]!r}")
    return value


def mark_failed(ax: AxCampaign, trial_index: int, reason: str) -> None:
    """Mark a trial FAILED: its point may be proposed again."""
    ax.client.mark_trial_failed(trial_index=trial_index, failed_reason=reason)


def mark_abandoned(ax: AxCampaign, trial_index: int) -> None:
    """Mark a trial ABANDONED: its point is never proposed again."""
    ax.client.mark_trial_abandoned(trial_index=trial_index)


# ---------------------------------------------------------------- read
def parameters(ax: AxCampaign, trial_index: int) -> dict[str, float]:
    """``{"v": mm/s, "a": mm/s², "j": mm/s³}`` of one trial."""
    arm = ax.experiment.trials[trial_index].arms[0]
    return {name: float(arm.parameters[name]) for name in INPUTS}


def generation_node(ax: AxCampaign, trial_index: int) -> str | None:
    """The name of the node that generated a trial (``"Sobol"``); ``None`` for a trial
    attached from outside Ax."""
    summary = ax.client.summarize(trial_indices=[trial_index])
    if "generation_node" not in summary.columns:
        return None
    node = summary["generation_node"].iloc[0]
    return None if node is None or node != node else str(node)  # NaN: no node


def trial_statuses(ax: AxCampaign) -> dict[int, str]:
    """``{trial_index: status}`` with status one of "running", "completed", "failed",
    "abandoned" (lower-case Ax names; e.g. to check the ledger against Ax)."""
    return {int(i): t.status.name.lower() for i, t in ax.experiment.trials.items()}


def observations(ax: AxCampaign) -> dict[int, dict[str, tuple[float, float]]]:
    """Completed data ``{trial_index: {metric: (mean, sem)}}`` (sem NaN when not given), raw units."""
    df = ax.experiment.lookup_data().df
    out: dict[int, dict[str, tuple[float, float]]] = {}
    for row in df.itertuples():
        out.setdefault(int(row.trial_index), {})[str(row.metric_name)] = (float(row.mean), float(row.sem))
    return out


# ---------------------------------------------------------------- the campaign's handle
class Optimizer:
    """An :class:`AxCampaign` made by :func:`make_client`, held for one campaign, in ledger terms."""

    def __init__(self, ax: AxCampaign) -> None:
        self.ax = ax

    @classmethod
    def new(cls, config: Config, *, sobol_drawn: int = 0) -> Optimizer:
        """A fresh experiment for ``config`` whose Sobol sequence starts after ``sobol_drawn``
        points."""
        return cls(make_client(config.search.bounds(), config.objective.cycle_time_max_s,
                               seed=config.campaign.seed, sobol_drawn=sobol_drawn))

    @classmethod
    def rebuild(cls, config: Config, trials: Sequence[Trial]) -> Optimizer:
        """The experiment of a ledger: each trial attached under its ``ax_index`` with its outcome.

        Ledger -> Ax: ``completed`` is completed with its mean and SEM; ``failed`` is FAILED,
        except a candidate refused before any attempt (outside the safety envelope), which is
        ABANDONED so that it is never proposed again; ``abandoned`` (Ctrl-C) is FAILED (Ax may
        propose the point again); ``running`` stays RUNNING (re-run on resume). The Sobol
        sequence goes on after the ledger's ``initial`` trials.

        Raises
        ------
        StateError
            The ledger's Ax indices are not 0, 1, 2, ... in ledger order (a hand-edited file).
        """
        rows = [t for t in trials if t.ax_index is not None]
        optimizer = cls.new(config, sobol_drawn=sum(t.kind == "initial" for t in rows))
        completed = {}
        for trial in rows:
            index = optimizer.attach(trial.params)
            if index != trial.ax_index:
                raise StateError(f"ledger trial {trial.index} has Ax index {trial.ax_index}, expected "
                                 f"{index} (the ledger's Ax indices must count up from 0)")
            if trial.status == "completed":
                completed[index] = (_metrics(trial.mean), _metrics(trial.sem))
            elif trial.status == "failed" and not trial.attempts:
                optimizer.abandon(index)
            elif trial.status != "running":
                optimizer.fail(index, trial.error or trial.status)
        complete_many(optimizer.ax, completed)  # one data attachment: linear in the trials
        return optimizer

    def propose(self, q: int) -> list[tuple[int, dict[str, float]]]:
        """``q`` Sobol trials, ``[(ax_index, params), ...]`` in index order."""
        return sorted(propose(self.ax, q).items())

    def complete(self, ax_index: int, mean: Mapping[str, float], sem: Mapping[str, float]) -> None:
        complete(self.ax, ax_index, mean=_metrics(mean), sem=_metrics(sem))

    def attach(self, params: Mapping[str, float]) -> int:
        """Add a trial chosen outside Ax (a model proposal, a grid point, a transfer start, the
        GA's confirmation point); returns its index."""
        return attach(self.ax, params)

    def fail(self, ax_index: int, reason: str) -> None:
        mark_failed(self.ax, ax_index, reason)

    def abandon(self, ax_index: int) -> None:
        mark_abandoned(self.ax, ax_index)


def _metrics(features: Mapping[str, float]) -> dict[str, float]:
    """Ledger feature names -> Ax metric names."""
    return {METRIC_OF_FEATURE[k]: v for k, v in features.items()}
