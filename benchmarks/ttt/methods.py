"""The methods compared, as a registry: one :class:`Method` per entry of :data:`METHODS`.

Every method spends its budget on the same simulated cell (the problem's
:meth:`~benchmarks.ttt.problems.Problem.simulator` with the task's seed, a
:class:`~adapters.simulated.SimulatedCell` or :class:`~adapters.mujoco_cell.MujocoCell`, 4
repeats per trial) and is measured the same way (:func:`agent.measure.trial_features`). What
differs is who picks the next ``(v, a, j)`` and what the method recommends after ``n`` trials:

* quietframe (``qf-*``): the campaign's own rule — the incumbent after each trial
  (:func:`agent.ledger.incumbent`) and, at the budget, the GA-polished, confirmed
  recommendation (:meth:`agent.campaign.Campaign.recommend`);
* every other method: the best observed feasible trial by measured means (measured cycle time
  <= Td, least measured vibration); none while no trial has met Td;
* the paper's grid (``grid``): 315 grid trials, GPR + GA, one confirmation trial; it has a
  recommendation only at the end (trial 316).

Adding a method is one entry: a quietframe variant is :func:`quietframe` with config
overrides (issue 9's physics-informed surrogate is one line, ``qf-physics``), any other optimiser is a
:class:`Sampler` (``ask``/``tell``) wrapped by :func:`ask_tell`.

All heavy libraries (torch, Ax, Optuna) are imported inside the functions, so the command
line and the aggregation run without them.
"""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from benchmarks.ttt.problems import INPUTS, Problem

REPEATS = 4  # paper: every trial is 4 repeats of 4 cycles


@dataclass(frozen=True)
class Task:
    """One benchmark run: a method on a problem at one Td with one seed and budget.

    ``td_s`` is in s; ``budget`` counts trials (the grid ignores it: 315 + 1).
    """

    problem: Problem
    td_label: str
    td_s: float
    method: str
    seed: int
    budget: int

    def key(self) -> str:
        return f"{self.problem.name}/{self.td_label}/{self.method}/b{self.budget}-s{self.seed}"


Params = dict[str, float]
Trace = dict[str, Any]


@dataclass(frozen=True)
class Method:
    """A registry entry.

    Attributes
    ----------
    name : str
        Identifier (``--methods``, cache paths, table rows).
    label : str
        One line for the table legend.
    run : callable
        ``run(task) -> trace`` (see :func:`finish_trace` for the fields).
    quick : bool
        Part of ``--quick``.
    grid : bool
        A fixed 316-trial design (budget ignored, recommendation only at the end).
    default : bool
        Part of the default method list (variants tried for tuning are not).
    """

    name: str
    label: str
    run: Callable[[Task], Trace]
    quick: bool = False
    grid: bool = False
    default: bool = True


# ------------------------------------------------------------------ shared helpers


def quiet_libraries() -> None:
    """Silence INFO logging (Ax logs every trial; its loggers set their own levels, so the
    switch is global) and Optuna's (called in every worker)."""
    logging.disable(logging.INFO)
    try:
        import optuna

        optuna.logging.set_verbosity(optuna.logging.WARNING)
    except ImportError:
        pass


def best_feasible_prefix(measured: list[list[float]], td_s: float) -> list[Params | None]:
    """After each trial, the best observed feasible point (measured T <= Td, least measured A).

    ``measured`` rows are ``[v, a, j, T_s, A_m_s2]`` (NaN features for a failed trial).
    """
    recs: list[Params | None] = []
    best: tuple[float, Params] | None = None
    for v, a, j, cycle_time, vib in measured:
        if np.isfinite(cycle_time) and np.isfinite(vib) and cycle_time <= td_s \
                and (best is None or vib < best[0]):
            best = (vib, {"v": v, "a": a, "j": j})
        recs.append(None if best is None else dict(best[1]))
    return recs


def finish_trace(task: Task, measured: list[list[float]], recs: list[Params | None], *,
                 propose_s: list[float], started: float, **extra: Any) -> Trace:
    """The cached result of one task: measured trials, recommendations and their truth.

    Fields: ``trials`` (rows ``[v, a, j, T_s, A]`` of measured means), ``recs`` (after trial
    ``n = 1..N``: ``[v, a, j]`` or None), ``rec_truth`` (their noise-free ``[T_s, A]``),
    ``propose_s`` (wall time of each proposal, s), ``wall_s`` and any ``extra`` (``ga_s``,
    ``fit_s``, ``note``, ``kinds``, ``amplitude_law``: per trial, whether the vibration prior
    that proposed it integrated a nonlinear main mode, ``mode_drive``: whether it drove each
    frame mode by its own mix).
    """
    rec_rows = [None if rec is None else [float(rec[k]) for k in INPUTS] for rec in recs]
    # Each distinct recommendation once, in one batch (a MuJoCo evaluation costs ~80 ms).
    distinct = list(dict.fromkeys(tuple(x) for x in rec_rows if x is not None))
    truth: dict[tuple[float, ...], list[float]] = {}
    if distinct:
        cycle, vib = task.problem.simulator(task.seed).true_features_many(np.array(distinct))
        truth = {x: [float(t), float(a)] for x, t, a in zip(distinct, cycle, vib, strict=True)}
    rec_truth = [None if x is None else truth[tuple(x)] for x in rec_rows]
    return {
        "trials": [[_round(x) for x in row] for row in measured],
        "recs": rec_rows,
        "rec_truth": rec_truth,
        "propose_s": [round(t, 4) for t in propose_s],
        "wall_s": round(time.perf_counter() - started, 2),
        **extra,
    }


def _round(x: float) -> float | None:
    return None if not np.isfinite(x) else float(f"{x:.7g}")


# ------------------------------------------------------------------ ask/tell baselines


class Sampler(Protocol):
    """An optimiser seen from the benchmark: propose one point, learn one measurement."""

    def ask(self) -> Params: ...

    def tell(self, params: Params, mean: Mapping[str, float] | None,
             sem: Mapping[str, float] | None) -> None: ...


def ask_tell(factory: Callable[[Task], Sampler]) -> Callable[[Task], Trace]:
    """A :attr:`Method.run` from a sampler factory: ask, simulate 4 repeats, measure, tell.

    A trial whose signals give no features (:class:`agent.measure.BadSignal`) or that the cell
    refuses (:class:`adapters.AdapterError`: the MuJoCo cell's drives cannot follow) still
    costs its trial; the sampler is told ``mean=None``.
    """

    def run(task: Task) -> Trace:
        from adapters import AdapterError, MotionParams
        from agent.measure import BadSignal, trial_features

        started = time.perf_counter()
        cell = task.problem.simulator(task.seed)
        sampler = factory(task)
        measured: list[list[float]] = []
        propose_s: list[float] = []
        for _ in range(task.budget):
            t0 = time.perf_counter()
            params = sampler.ask()
            propose_s.append(time.perf_counter() - t0)
            try:
                features = trial_features(cell.run_trial(MotionParams(**params), repeats=REPEATS))
                mean, sem = features.mean, features.sem
            except (BadSignal, AdapterError):
                mean = sem = None
            sampler.tell(params, mean, sem)
            cycle_time, vib = (mean["cycle_time_s"], mean["vibration"]) if mean else (np.nan, np.nan)
            measured.append([params["v"], params["a"], params["j"], cycle_time, vib])
        return finish_trace(task, measured, best_feasible_prefix(measured, task.td_s),
                            propose_s=propose_s, started=started)

    return run


class _Fixed:
    """Points fixed in advance (uniform random or scrambled Sobol)."""

    def __init__(self, points: np.ndarray) -> None:
        self.points, self.next = points, 0

    def ask(self) -> Params:
        row = self.points[self.next]
        self.next += 1
        return {k: float(x) for k, x in zip(INPUTS, row, strict=True)}

    def tell(self, params: Params, mean: Mapping[str, float] | None,
             sem: Mapping[str, float] | None) -> None:
        del params, mean, sem


def _random(task: Task) -> Sampler:
    box = task.problem.bounds()
    rng = np.random.default_rng(task.seed)
    return _Fixed(box[0] + rng.random((task.budget, 3)) * (box[1] - box[0]))


def _sobol(task: Task) -> Sampler:
    from scipy.stats import qmc

    box = task.problem.bounds()
    m = max(int(np.ceil(np.log2(max(task.budget, 2)))), 1)
    unit = qmc.Sobol(3, scramble=True, seed=task.seed).random_base2(m)[: task.budget]
    return _Fixed(box[0] + unit * (box[1] - box[0]))


class _AxDefault:
    """Ax's ``Client`` with its default generation strategy and the outcome constraint."""

    def __init__(self, task: Task) -> None:
        from ax.api import Client, RangeParameterConfig

        self.client = Client(random_seed=task.seed)
        self.client.configure_experiment(
            parameters=[RangeParameterConfig(name=k, parameter_type="float",
                                             bounds=tuple(map(float, task.problem.search[k])))
                        for k in INPUTS],
            name="ax_default")
        self.client.configure_optimization(objective="-vibration",
                                           outcome_constraints=[f"cycle_time <= {task.td_s!r}"])
        self.index: int | None = None

    def ask(self) -> Params:
        ((self.index, params),) = self.client.get_next_trials(max_trials=1).items()
        return {k: float(params[k]) for k in INPUTS}

    def tell(self, params: Params, mean: Mapping[str, float] | None,
             sem: Mapping[str, float] | None) -> None:
        assert self.index is not None
        if mean is None or sem is None:
            self.client.mark_trial_failed(trial_index=self.index, failed_reason="no features")
            return
        self.client.complete_trial(trial_index=self.index, raw_data={
            "vibration": (mean["vibration"], sem["vibration"]),
            "cycle_time": (mean["cycle_time_s"], sem["cycle_time_s"])})


class _Optuna:
    """An Optuna study (ask/tell) minimising vibration with ``T − Td <= 0`` as a constraint.

    Optuna >= 5 takes the constraint per trial (``Trial.set_constraint``; its
    ``constraints_func`` argument is deprecated there); Optuna 4 through ``constraints_func``.
    Both reach the same sampler code (the trial's constraint values, feasible when <= 0).
    """

    def __init__(self, task: Task, kind: str) -> None:
        import optuna

        samplers = {"gp": optuna.samplers.GPSampler, "tpe": optuna.samplers.TPESampler}
        self.per_trial = hasattr(optuna.trial.Trial, "set_constraint")
        kwargs: dict[str, Any] = {"seed": task.seed}
        if not self.per_trial:
            kwargs["constraints_func"] = lambda trial: list(trial.user_attrs["constraint"])
        self.study = optuna.create_study(direction="minimize", sampler=samplers[kind](**kwargs))
        self.task = task
        self.trial: Any = None

    def ask(self) -> Params:
        self.trial = self.study.ask()
        return {k: float(self.trial.suggest_float(k, *map(float, self.task.problem.search[k])))
                for k in INPUTS}

    def tell(self, params: Params, mean: Mapping[str, float] | None,
             sem: Mapping[str, float] | None) -> None:
        import optuna

        if mean is None:
            self.study.tell(self.trial, state=optuna.trial.TrialState.FAIL)
            return
        violation = mean["cycle_time_s"] - self.task.td_s
        if self.per_trial:
            self.trial.set_constraint("cycle_time", violation)
        else:
            self.trial.set_user_attr("constraint", [violation])
        self.study.tell(self.trial, mean["vibration"])


# ------------------------------------------------------------------ quietframe


@dataclass
class _Timer:
    """Wall times of the calls of one wrapped function, s."""

    calls: list[float] = field(default_factory=list)
    spans: list[tuple[float, float]] = field(default_factory=list)  # (start, end), perf_counter s

    def wrap(self, func: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return func(*args, **kwargs)
            finally:
                t1 = time.perf_counter()
                self.calls.append(t1 - t0)
                self.spans.append((t0, t1))

        return timed

    def within(self, outer: _Timer) -> list[float]:
        """The wall times of this timer's calls made during one of ``outer``'s, s."""
        return [t1 - t0 for t0, t1 in self.spans if any(a <= t0 and t1 <= b for a, b in outer.spans)]


def quietframe(overrides: Mapping[str, Mapping[str, Any]] | None = None, *,
               mode: str = "active", sources: Callable[[Task], list[Path]] | None = None
               ) -> Callable[[Task], Trace]:
    """A :attr:`Method.run` for a quietframe campaign with config ``overrides``.

    ``sources(task)`` names earlier campaigns' state files to start from (``run --from``).

    The campaign runs in a temporary directory (state and recordings are not kept); the
    proposal, the final surrogate fit and the GA polish are timed by wrapping the campaign's
    own methods on the instance.
    """

    def run(task: Task) -> Trace:
        from agent.campaign import Campaign, TrialEvent
        from agent.config import parse_config

        started = time.perf_counter()
        config = parse_config(task.problem.config(task.td_s, seed=task.seed, budget=task.budget,
                                                  repeats=REPEATS, overrides=overrides),
                              task.key())
        propose, fit, polish = _Timer(), _Timer(), _Timer()
        with tempfile.TemporaryDirectory(prefix="qf-bench-") as tmp:
            campaign = Campaign(config, Path(tmp) / "state.json", mode=mode,  # type: ignore[arg-type]
                                sources=sources(task) if sources else ())
            # The proposal: Ax's (its model fit included) or, for surrogate = "physics", the frame
            # identification, the surrogate fit and agent.model.acquisition's search.
            campaign._candidates = propose.wrap(campaign._candidates)  # type: ignore[method-assign]
            campaign.surrogate = fit.wrap(campaign.surrogate)  # type: ignore[method-assign]
            campaign.polish = polish.wrap(campaign.polish)  # type: ignore[method-assign]
            # The incumbent after each completed trial, as the campaign saw it then (its rule
            # uses the surrogate refitted after that trial).
            seen: list[Params | None] = []

            def record(event: TrialEvent) -> None:
                if event.trial.status == "completed":
                    seen.append(None if event.incumbent is None else dict(event.incumbent.params))

            state = campaign.run(None if mode == "grid" else task.budget, notify=record)
        done = state.counted()
        measured = [[t.params["v"], t.params["a"], t.params["j"], t.mean["cycle_time_s"],
                     t.mean["vibration"]] for t in done]
        if mode == "grid":  # the paper's pipeline recommends only after GPR + GA
            seen = [None] * len(done)
        final = {k: state.recommendation[k] for k in INPUTS} if state.recommendation else seen[-1]
        recs = [*seen[: len(done) - 1], final]
        fit_s = max(fit.calls, default=0.0)  # a fit takes seconds, a cached call microseconds
        ga_s = sum(polish.calls) - sum(fit.within(polish))  # polish refits only if nothing did before
        rec = state.recommendation or {}
        return finish_trace(task, measured, recs, propose_s=propose.calls, started=started,
                            kinds=[t.kind for t in done], fit_s=round(fit_s, 3),
                            amplitude_law=[bool(t.surrogate and t.surrogate.get("vibration", {})
                                                .get("amplitude_law")) for t in done],
                            mode_drive=[bool(t.surrogate and t.surrogate.get("vibration", {})
                                             .get("mode_drive")) for t in done],
                            ga_s=round(ga_s, 3) if polish.calls else None,
                            note=rec.get("note"))

    return run


# ------------------------------------------------------------------ the registry

# Issue 19: the earlier campaign a transfer starts from: a finished 12-trial default campaign on
# problem ``name`` at its hard Td with the task's seed (benchmarks.ttt.finished).
TRANSFER_SOURCE_BUDGET = 12


def _finished_source(name: str) -> Callable[[Task], list[Path]]:
    def sources(task: Task) -> list[Path]:
        from benchmarks.ttt.finished import finished_campaign
        from benchmarks.ttt.problems import all_problems, targets

        problem = all_problems()[name]
        return [finished_campaign(problem, targets(problem)["hard"], task.seed, TRANSFER_SOURCE_BUDGET)]

    return sources


# The published surrogate (docs/method.md §5) with session 1's 5 Sobol trials: the quietframe
# baselines and the paper's grid pin both, since the default is "physics" with 3.
PLAIN = {"campaign": {"surrogate": "plain", "initial_trials": 5}}


def _entries() -> list[Method]:
    return [
        Method("qf-physics", "quietframe's default: fused fitness, cycle-time and vibration priors "
               "(surrogate = physics), 3 Sobol", quietframe(), quick=True),
        Method("qf-physics-i5", "quietframe's default with 5 Sobol initial trials",
               quietframe({"campaign": {"initial_trials": 5}})),
        Method("qf-fused", "quietframe, plain surrogate: log-EI of the fused fitness, 5 Sobol",
               quietframe(PLAIN)),
        # Issue 13: the default with the prior switched off (the same campaign as qf-fused-i3),
        # the yardstick of "never worse than the plain surrogate".
        Method("qf-plain", "quietframe's default with the plain surrogate (fused, 3 Sobol)",
               quietframe({"campaign": {"surrogate": "plain"}}), default=False),
        Method("qf-constrained", "quietframe, plain surrogate, constrained log-EI (campaign.acquisition)",
               quietframe({"campaign": {"acquisition": "constrained", "initial_trials": 5}})),
        Method("qf-cycle-time", "quietframe, fused, cycle-time prior only (surrogate = cycle_time)",
               quietframe({"campaign": {"surrogate": "cycle_time", "initial_trials": 5}})),
        Method("ax-default", "Ax Client, default generation strategy, outcome constraint",
               ask_tell(_AxDefault), quick=True),
        Method("optuna-gp", "Optuna GPSampler, cycle-time constraint",
               ask_tell(lambda task: _Optuna(task, "gp"))),
        Method("optuna-tpe", "Optuna TPESampler, cycle-time constraint",
               ask_tell(lambda task: _Optuna(task, "tpe")), quick=True),
        Method("sobol", "scrambled Sobol, best observed feasible", ask_tell(_sobol)),
        Method("random", "uniform random, best observed feasible", ask_tell(_random), quick=True),
        Method("grid", "paper: 315-point grid, two-kernel GPR, GA, confirmation",
               quietframe(PLAIN, mode="grid"), grid=True),
        # Variants for choosing the default (issue 7 "What to act on"); not in the default list.
        *[Method(f"qf-{acq}-i{n}", f"quietframe, plain surrogate, {acq} log-EI, {n} Sobol initial trials",
                 quietframe({"campaign": {"acquisition": acq, "initial_trials": n, "surrogate": "plain"}}),
                 default=False)
          for acq in ("fused", "constrained") for n in (3, 8, 12)],
        Method("qf-physics-i8", "quietframe's default with 8 Sobol initial trials",
               quietframe({"campaign": {"initial_trials": 8}}), default=False),
        *[Method(f"qf-from-{name}", f"quietframe's default, run --from a finished {name} campaign (issue 19)",
                 quietframe(sources=_finished_source(name)), default=False)
          for name in ("paper", "stiff_short")],
    ]


METHODS: dict[str, Method] = {m.name: m for m in _entries()}
