"""The active-learning campaign: propose, check, run, measure, record, save — and resume.

One loop serves every adapter. After each state change the whole state (config and ledger)
is written atomically, so a crash, a kill or a pulled cable loses at most the trial that was
running; that trial is found "running" on resume and re-run, never counted twice. The ledger
is the one record: Ax's experiment is rebuilt from it when a process first needs Ax.

Rules spelled out:

* The budget counts completed trials (they carry data), GA confirmations included — those
  of ``quietframe polish --confirm`` too. A candidate whose runs fail is retried
  ``campaign.max_retries`` times, then recorded as failed; after ``MAX_CONSECUTIVE_FAILED``
  failed candidates in a row the campaign stops cleanly — the adapter is broken, more trials
  would only burn robot time.
* Whatever an adapter raises (its factory, ``run_trial``, ``close``) is a failed attempt, its
  type and message in the ledger; only Ctrl-C (KeyboardInterrupt) ends the campaign. After
  an exception that is not an :class:`~adapters.AdapterError` (the adapter's own report of a
  failed trial) the adapter's state is unknown: it is closed and built afresh for the next
  attempt.
* A confirmation trial confirms the Td it was polished for: the recommendation and the
  "already confirmed" check of a run use only confirmations of the run's own Td.
* A candidate outside the safety envelope is refused before the adapter sees it, recorded as
  failed and never proposed again.
* The incumbent is the best completed trial by the rule of :mod:`agent.ledger` (which also
  holds every other read-only query of the ledger).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from adapters import Adapter, AdapterError, MotionParams, Recording, load_adapter
from adapters.envelope import EnvelopeViolation, SafetyEnvelope
from agent.config import Config, ConfigError, parse_config
from agent.ledger import (
    Priors,
    choice_record,
    describe_mode_drive,
    exploring_surrogate,
    fit_surrogate,
    hyperparameter_record,
    incumbent,
    is_feasible,
    physics_priors,
    trial_recordings,
)
from agent.measure import trial_features
from agent.proposers import Proposal, confirmation, proposer_for
from agent.state import (
    Attempt,
    CampaignError,
    CampaignMode,
    CampaignState,
    StateError,
    Trial,
    TrialKind,
    load_state,
    new_state,
    now_iso,
    save_recordings,
    save_state,
)

if TYPE_CHECKING:  # imported where used: reading a campaign (status) needs neither Ax nor torch
    from agent.ax_engine import Optimizer
    from agent.model.surrogate import TwoKernelGPR
    from agent.polish import Polished
    from agent.transfer import Transfer

log = logging.getLogger(__name__)

# Ours: failed candidates in a row after which the adapter is taken to be broken.
MAX_CONSECUTIVE_FAILED = 3
# Ours: a budget this small ends without GA polish (two searched trials fit no useful GP).
MIN_BUDGET_FOR_POLISH = 4
# Ours: the confirmed GA optimum wins unless an observed trial beat it by more than this many
# combined standard errors of the two vibration means (i.e. beyond repeat-to-repeat noise).
CONFIRM_NOISE_MARGIN = 2.0


def describe_error(exc: BaseException) -> str:
    """``"Type: message"`` on one line (ledger entries and error messages stay one line)."""
    message = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {message}" if message else type(exc).__name__


@dataclass(frozen=True)
class TrialEvent:
    """What a progress display gets after every finished trial."""

    trial: Trial
    completed: int
    budget: int
    incumbent: Trial | None


ProgressCallback = Callable[[TrialEvent], None]


def _config_without_budget(config: dict[str, Any]) -> dict[str, Any]:
    campaign = {k: v for k, v in config["campaign"].items() if k != "budget"}
    return {**config, "campaign": campaign}


def _first_difference(a: Any, b: Any, prefix: str = "") -> str | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            diff = _first_difference(a.get(key), b.get(key), f"{prefix}{key}.")
            if diff:
                return diff
        return None
    return prefix.rstrip(".") if a != b else None


def open_state(config: Config, state_path: Path, mode: CampaignMode = "active") -> CampaignState:
    """Load ``state_path`` if it exists (checking it belongs to ``config`` and ``mode``), else
    start one."""
    if not state_path.exists():
        return new_state(config.as_plain(), mode)
    state = load_state(state_path)
    if state.mode != mode:
        verb = "quietframe grid" if state.mode == "grid" else "quietframe run"
        raise StateError(f"{state_path}: this is a {state.mode} campaign; resume it with {verb}")
    stored = _config_without_budget(parse_config(state.config, str(state_path)).as_plain())
    given = _config_without_budget(config.as_plain())
    diff = _first_difference(stored, given)
    if diff:
        raise StateError(f"{state_path}: this campaign was started with a different config "
                         f"({diff} differs); use a new --state file or the original config")
    return state


def envelope_for(config: Config) -> SafetyEnvelope:
    """The config's safety envelope, after checking the whole search box lies inside it.

    Raises
    ------
    ConfigError
        A corner of ``[search]`` is outside ``[safety]``: the optimiser would propose
        candidates the robot must refuse.
    """
    envelope = SafetyEnvelope.from_config(config.as_plain())
    box = config.search
    for corner in (MotionParams(box.v[0], box.a[0], box.j[0]), MotionParams(box.v[1], box.a[1], box.j[1])):
        found = envelope.violations(corner)
        if found:
            raise ConfigError(f"[search] reaches outside the safety envelope: {found[0]}; narrow "
                              "[search] or widen [safety]")
    return envelope


class Campaign:
    """Run or resume the campaign of ``config`` whose state lives in ``state_path``.

    Parameters
    ----------
    config : Config
        The validated campaign file.
    state_path : path
        The JSON state file; recordings go to ``<stem>.recordings/`` beside it.
    adapter_factory : callable, optional
        Builds the adapter from the plain config (default :func:`adapters.load_adapter`).
    mode : {"active", "grid"}
        Sobol then model-chosen trials, or every ``[grid]`` point (the paper's baseline).
    warn : callable, optional
        Gets the one line that says the trials measure another cell than ``[cell]`` (once per
        campaign; default: a logged warning).
    sources : sequence of path, optional
        Earlier campaigns' state files to start from (``run --from``, :mod:`agent.transfer`);
        a resumed campaign re-reads the ones it started from.
    """

    def __init__(
        self,
        config: Config,
        state_path: str | Path,
        adapter_factory: Callable[[dict[str, Any]], Adapter] = load_adapter,
        mode: CampaignMode = "active",
        warn: Callable[[str], None] | None = None,
        sources: Sequence[str | Path] = (),
    ) -> None:
        self.config = config
        self.warn = warn or log.warning
        self.state_path = Path(state_path)
        self.adapter_factory = adapter_factory
        self.state = open_state(config, self.state_path, mode)
        self.proposer = proposer_for(self.state.mode)
        self.envelope = envelope_for(config)
        self._optimizer: Optimizer | None = None  # Ax, imported and rebuilt on first use
        self._adapter: Adapter | None = None
        self._surrogate: tuple[int, TwoKernelGPR] | None = None
        self._recordings: dict[int, list[Recording]] = {}  # trial index -> its repeats
        self.transfer: Transfer | None = None  # earlier campaigns it starts from (run --from)
        if sources or self.state.provenance:
            from agent.transfer import Transfer

            self.transfer = Transfer.open(self.state, sources, config, self.state_path)

    @property
    def optimizer(self) -> Optimizer:
        """The Ax handle, rebuilt from the ledger when first needed (so before the ledger next
        changes): reading a campaign (polish without confirmation) never imports Ax."""
        if self._optimizer is None:
            from agent.ax_engine import Optimizer

            self._optimizer = Optimizer.rebuild(self.config, self.state.trials)
        return self._optimizer

    # -- state --------------------------------------------------------------------------------

    def save(self) -> None:
        """Write the state atomically (the ledger; Ax is rebuilt from it, nothing of Ax is saved)."""
        save_state(self.state_path, self.state)

    @property
    def td_s(self) -> float:
        return self.config.objective.cycle_time_max_s

    def incumbent(self) -> Trial | None:
        return incumbent(self.state, self.td_s)

    # -- running ------------------------------------------------------------------------------

    def _adapter_or_open(self) -> Adapter:
        if self._adapter is None:
            self._adapter = self.adapter_factory(self.config.as_plain())
        return self._adapter

    def close(self) -> None:
        """Close the adapter (if open); a failing ``close`` is logged and noted in the state."""
        error = self._drop_adapter()
        if error is not None:
            log.warning("closing the adapter failed: %s", error)
            self.state.events.append(f"{now_iso()} closing the adapter failed: {error}")
            self.save()

    def _drop_adapter(self) -> str | None:
        """Close and forget the adapter; the close error (one line) if it raised one."""
        adapter, self._adapter = self._adapter, None
        if adapter is None:
            return None
        try:
            adapter.close()
        except Exception as exc:  # a broken adapter's close must not hide what went before
            return describe_error(exc)
        return None

    def _new_trial(self, proposal: Proposal) -> Trial:
        trial = Trial(index=len(self.state.trials), ax_index=proposal.ax_index, kind=proposal.kind,
                      params={k: float(v) for k, v in proposal.params.items()}, status="running",
                      expected_improvement=proposal.expected_improvement, surrogate=proposal.surrogate)
        self.state.trials.append(trial)
        return trial

    def _finish(self, trial: Trial, status: str, error: str | None = None, *, retire: bool = False) -> None:
        """End a trial in the ledger and in Ax; ``retire`` marks it ABANDONED there (never to
        be proposed again), otherwise a failed or interrupted trial is FAILED."""
        # Ax is rebuilt from the ledger (as the trial still runs) before the ledger row changes.
        optimizer = self.optimizer if trial.ax_index is not None else None
        trial.status = status  # type: ignore[assignment]
        trial.error = error
        if optimizer is not None and trial.ax_index is not None:
            if status == "completed":
                optimizer.complete(trial.ax_index, trial.mean, trial.sem)
            elif retire:
                optimizer.abandon(trial.ax_index)
            else:
                optimizer.fail(trial.ax_index, error or status)
        self.save()

    def execute(self, trial: Trial, repeats: int) -> None:
        """Run one ledger trial to an end state (completed, failed or abandoned) and save."""
        try:
            params = MotionParams(**trial.params)
            self.envelope.check(params)
        except (EnvelopeViolation, ValueError) as exc:
            trial.note = "refused before reaching the adapter"
            self._finish(trial, "failed", f"outside the safety envelope: {exc}", retire=True)
            return
        for _ in range(self.config.campaign.max_retries + 1):
            attempt = Attempt(started_at=now_iso())
            trial.attempts.append(attempt)
            self.save()
            started = time.monotonic()
            try:
                recordings = self._adapter_or_open().run_trial(params, repeats=repeats)
                features = trial_features(recordings)
            except KeyboardInterrupt:
                attempt.finished_at, attempt.error = now_iso(), "interrupted (Ctrl-C)"
                trial.note = "interrupted by the operator; not counted"
                self._finish(trial, "abandoned", "interrupted (Ctrl-C)")
                raise
            except Exception as exc:  # whatever the adapter raised: a failed attempt (docstring)
                attempt.finished_at, attempt.error = now_iso(), describe_error(exc)
                if not isinstance(exc, AdapterError):
                    close_error = self._drop_adapter()
                    if close_error is not None:
                        attempt.error += f"; closing the adapter then failed: {close_error}"
                self.save()
                continue
            attempt.finished_at = now_iso()
            trial.duration_s = time.monotonic() - started
            trial.recordings = save_recordings(self.state_path, f"trial-{trial.index:04d}", recordings)
            self._recordings[trial.index] = recordings
            trial.per_repeat, trial.mean, trial.sem = features.per_repeat, features.mean, features.sem
            trial.flags = features.flags
            self._finish(trial, "completed")
            return
        tries = len(trial.attempts)
        self._finish(trial, "failed", f"{tries} attempt(s) failed; last: {trial.attempts[-1].error}")

    def _resume_interrupted(self, notify: ProgressCallback | None, budget: int) -> None:
        for trial in self.state.trials:
            if trial.status == "running" and trial.kind == "check":  # its verdict is gone with it
                trial.status, trial.note = "abandoned", "check interrupted; not judged"
            elif trial.status == "running":
                trial.note = "interrupted (process ended mid-trial); re-run on resume"
                self.state.events.append(f"{now_iso()} trial {trial.index} re-run after interruption")
                self.execute(trial, self._repeats(trial))
                self._refit()
                self._notify(notify, trial, budget)

    def _repeats(self, trial: Trial) -> int:
        campaign = self.config.campaign
        return campaign.confirm_repeats if trial.kind == "confirm" else campaign.repeats

    def _notify(self, notify: ProgressCallback | None, trial: Trial, budget: int) -> None:
        if notify is not None:
            notify(TrialEvent(trial, len(self.state.counted()), budget, self.incumbent()))

    def run(self, budget: int | None = None, notify: ProgressCallback | None = None) -> CampaignState:
        """Spend the budget (total completed trials, the confirmation included).

        Active mode: ``budget - 1`` trials, Sobol then model-chosen; grid mode: every point of
        ``[grid]``. Then the GA polishes the optimum on the final surrogate and one more trial
        confirms it on the adapter (budgets below :data:`MIN_BUDGET_FOR_POLISH` skip this).
        Returns the final state.

        Raises
        ------
        CampaignError
            The adapter failed ``MAX_CONSECUTIVE_FAILED`` candidates in a row.
        KeyboardInterrupt
            After recording the running trial as abandoned and saving.
        """
        budget = self.budget(budget)
        polish_at_end = budget >= MIN_BUDGET_FOR_POLISH
        self.state.budget = budget
        self.save()
        try:
            self._resume_interrupted(notify, budget)
            self._search(budget - 1 if polish_at_end else budget, budget, notify)
            if self.stopped_early():
                self.state.events.append(f"{now_iso()} early stop after {len(self.state.counted())} "
                                         "trials: the acquisition expects no more improvement")
            if polish_at_end and not self._confirmed():
                self._polish_and_confirm(budget, notify)
            self.state.recommendation = self.recommend()
            self.save()
        finally:
            self.close()
        return self.state

    def budget(self, requested: int | None = None) -> int:
        """Total trials of this run: ``requested``, else the config's; a grid's is its size + 1."""
        if self.state.mode == "grid":
            return len(self.grid_points) + 1
        return requested or self.config.campaign.budget

    @property
    def grid_points(self) -> list[dict[str, float]]:
        """The ``[grid]`` points in order (docs/method.md §8), as ``{"v", "a", "j"}`` dicts."""
        return [dict(zip(("v", "a", "j"), map(float, p), strict=True))
                for p in self.config.grid.points()]

    def _candidates(self, search_budget: int) -> list[Proposal]:
        """The next batch, from the campaign's proposer (:mod:`agent.proposers`)."""
        return self.proposer.propose(self, search_budget)

    def stopped_early(self) -> bool:
        """The optional early stop (``campaign.early_stop_ei``): the last
        ``early_stop_trials`` model-based proposals all expected less improvement than that."""
        campaign = self.config.campaign
        if campaign.early_stop_ei is None:
            return False
        recent = [t for t in self.state.trials if t.kind == "model"][-campaign.early_stop_trials :]
        return len(recent) == campaign.early_stop_trials and all(
            t.expected_improvement is not None and t.expected_improvement < campaign.early_stop_ei
            for t in recent
        )

    def _search(self, search_budget: int, budget: int, notify: ProgressCallback | None) -> None:
        failed_in_a_row = 0
        while not self.proposer.done(self, search_budget):
            batch = [self._new_trial(proposal) for proposal in self._candidates(search_budget)]
            self.save()
            for trial in batch:
                self.execute(trial, self._repeats(trial))
                self._refit()
                self._notify(notify, trial, budget)
                failed_in_a_row = failed_in_a_row + 1 if trial.status == "failed" else 0
            if failed_in_a_row >= MAX_CONSECUTIVE_FAILED:
                raise CampaignError(f"{failed_in_a_row} candidates failed in a row; stopping "
                                    f"(state saved). Last error: {self.state.trials[-1].error}")

    def _confirms_of_this_td(self, trials: list[Trial]) -> list[Trial]:
        """The confirmation trials among ``trials`` polished for this run's Td.

        A confirmation without a recorded Td is taken to be of the config's Td."""
        return [t for t in trials if t.kind == "confirm"
                and (t.predicted or {}).get("td_s", self.td_s) == self.td_s]

    def _confirmed(self) -> bool:
        """Whether a confirmation of this Td ended after the last searched trial."""
        ended = [t for t in self.state.trials if t.status != "running" and t.kind != "check"]
        searched = [k for k, t in enumerate(ended) if t.kind != "confirm"]
        since_search = ended[searched[-1] + 1 :] if searched else ended
        return bool(self._confirms_of_this_td(since_search))

    def polish(self, td_s: float | None = None, *, cross_check: bool = False) -> Polished:
        """The GA's optimum of the fused fitness on the surrogate of all completed trials.

        ``td_s`` defaults to the config's required cycle time.
        """
        from agent.polish import polish

        campaign = self.config.campaign
        gp, vibrations = self._to_decide_on()
        return polish(gp, self.td_s if td_s is None else td_s, vibrations,
                      kappa=campaign.polish_kappa, seed=campaign.seed, cross_check=cross_check)

    def _to_decide_on(self) -> tuple[TwoKernelGPR, list[float]]:
        """The surrogate a polish minimises and the trials' vibrations (m/s²) that normalise its
        fitness: the frame's own, the sensor noise's bias divided out where the prior models
        one (:meth:`TwoKernelGPR.noise_free`, docs/method.md §9.9)."""
        gp = self.surrogate().noise_free()
        return gp, list(gp.Y_train_[:, 1])

    def surrogate(self) -> TwoKernelGPR:
        """The surrogates fitted to the completed trials (refitted only when data changed)."""
        n = len(self.state.counted())
        if n < 2:
            raise CampaignError(f"{self.state_path}: {n} completed trial(s); the surrogate needs 2")
        if self._surrogate is None or self._surrogate[0] != n:
            priors = physics_priors(self.state, str(self.state_path), self._recordings)
            self._record_cell(priors)
            gp = fit_surrogate(self.state, str(self.state_path), priors=priors, transfer=self.transfer)
            self._surrogate = (n, gp)
            mean, _ = gp.noise_free().predict(gp.X_train_)  # what the incumbent is chosen by
            # the last full fit's choice, which the fits up to the next one reuse (reused_choice)
            last = self.state.model_fit or {}
            choice = choice_record(gp, n) or last.get("choice")
            warm = hyperparameter_record(gp, n, last.get("hyperparameters"))  # the next fit's start
            self.state.model_fit = {"completed": n, "loo": gp.loo_summary(),
                                    "trials": [t.index for t in self.state.counted()],
                                    "vibration_mean": [float(m) for m in mean[:, 1]], "choice": choice,
                                    "hyperparameters": warm}
        return self._surrogate[1]

    def surrogate_without_vibration_prior(self) -> TwoKernelGPR:
        """The surrogate of the completed trials for the exploring proposals of ``[campaign]
        explore_every``: :func:`agent.ledger.exploring_surrogate` of the campaign's surrogate."""
        return exploring_surrogate(self.state, self.surrogate(), str(self.state_path))

    @property
    def model_from(self) -> int:
        """Completed trials from which the model proposes: ``initial_trials``, or the
        transfer's (``run --from``: :attr:`agent.transfer.Transfer.model_from`)."""
        return self.config.campaign.initial_trials if self.transfer is None else self.transfer.model_from

    def recordings(self) -> list[list[Recording]]:
        """The repeats of every completed trial, ledger order (:func:`trial_recordings`)."""
        return trial_recordings(self.state, self.state_path, self._recordings)

    def _refit(self) -> None:
        """Refit the surrogate once the model phase has begun, so that the incumbent is the
        model's (module docstring); the grid baseline fits only after its last point."""
        if self.state.mode != "grid" and len(self.state.counted()) >= max(2, self.model_from):
            self.surrogate()
            self.save()

    def _record_cell(self, priors: Priors) -> None:
        """Keep the measured cell in the state; say once per campaign when it is not ``[cell]``."""
        if priors.cell is None:
            return
        mismatches = list(priors.cell.mismatches)
        profile = None if priors.vibration is None else priors.vibration.profile
        if profile is not None:
            mismatches.append(f"the executed profile is the S-curve through {profile.describe()}")
        warned = bool(self.state.cell and self.state.cell.get("warned"))
        if mismatches and not warned:
            self.warn(f"the trials measure another cell than [cell] says: {', '.join(mismatches)}; "
                      "the physics prior follows the measured one")
            warned = True
        law = priors.frame_law
        nonlinear = priors.vibration is not None and priors.vibration.amplitude_law is not None
        law_warned = bool(self.state.cell and self.state.cell.get("frame_law_warned"))
        if nonlinear and not law_warned:
            self.warn(f"the frame's main mode changes with its amplitude ({law.describe()}): bolted joints "
                      "that slip? The physics prior follows the measured law")
            law_warned = True
        noise = None if priors.vibration is None else priors.vibration.sensor_noise
        noise_warned = bool(self.state.cell and self.state.cell.get("sensor_noise_warned"))
        if noise is not None and not noise_warned:
            self.warn(f"the frame IMU reads {noise[0]:.3g} m/s² RMS of noise at rest: its peaks inflate "
                      "the vibration index by a share that moves with (v, a, j); the prior models the "
                      "reading and the search minimises the frame's own vibration (check the sensor's "
                      "mounting and cable)")
            noise_warned = True
        z_gain = None if priors.vibration is None else priors.vibration.z_gain
        drive = None if priors.vibration is None else priors.vibration.mode_drive_record()
        drive_warned = bool(self.state.cell and self.state.cell.get("mode_drive_warned"))
        if drive is not None and not drive_warned:
            self.warn(f"the frame's modes are driven by where the platform is "
                      f"({describe_mode_drive(drive)}): a mode that rocks about an axis? The physics prior "
                      "drives each mode by its own mix")
            drive_warned = True
        self.state.cell = {**priors.cell.as_record(), "mismatches": mismatches,
                           "profile": None if profile is None else profile.as_record(), "z_gain": z_gain,
                           "mode_drive": drive, "mode_drive_warned": drive_warned,
                           "frame_law": None if law is None else {**law.as_record(), "significant": nonlinear,
                                                                   "summary": law.describe()},
                           "warned": warned, "frame_law_warned": law_warned,
                           "frame_multistart": priors.frame_multistart,
                           "sensor_noise": noise and {"rms_m_s2": noise[0], "fs_hz": noise[1]},
                           "sensor_noise_warned": noise_warned}

    def polish_targets(
        self, targets: list[float] | None, *, confirm: bool = False, curve_points: int = 10
    ) -> dict[str, Any]:
        """The paper's Table 2: the GA optimum per required cycle time, optionally confirmed.

        Returns
        -------
        dict
            ``targets``: one :class:`~agent.polish.Polished` dict per Td (plus ``measured``
            and ``confirm_trial`` when confirmed), ``tradeoff``: the least predicted
            vibration per Td over the data's cycle-time range.
        """
        from agent.polish import polish_with_curve, tradeoff_curve

        rows = []
        targets = targets or [self.td_s]
        campaign = self.config.campaign
        # Without confirmations every target and the curve see the same surrogate: polish them
        # side by side. A confirmation refits the surrogate, so then each target and the curve
        # are polished on the surrogate of their time.
        curve = None
        if confirm:  # lazily: each target's polish follows the previous confirmation
            each: Iterable[Polished] = (self.polish(td, cross_check=True) for td in targets)
        else:
            gp, vibrations = self._to_decide_on()
            each, curve = polish_with_curve(
                gp, targets, vibrations, curve_points=curve_points,
                kappa=campaign.polish_kappa, seed=campaign.seed, cross_check=True)
        for polished in each:
            row: dict[str, Any] = polished.as_dict()
            if confirm and polished.feasible:
                trial = self.confirm(polished)
                row["measured"] = ({"cycle_time": trial.mean["cycle_time_s"],
                                    "vibration": trial.mean["vibration"]} if trial.mean else None)
                row["confirm_trial"] = {"index": trial.index, "status": trial.status, "error": trial.error}
            rows.append(row)
        if curve is None:
            curve = tradeoff_curve(*self._to_decide_on(), n_points=curve_points,
                                   kappa=campaign.polish_kappa, seed=campaign.seed)
        return {"targets": rows, "tradeoff": curve}

    def confirm(self, polished: Polished) -> Trial:
        """Run a polished optimum on the adapter as a confirmation trial (recorded and saved)."""
        try:
            trial = self._new_trial(confirmation(self, polished))
            trial.predicted = {**polished.predicted, "td_s": polished.td_s, "fitness": polished.fitness,
                               "feasible": polished.feasible, "ga": polished.ga,
                               "cross_check": polished.cross_check, "message": polished.message}
            self.save()
            self.execute(trial, self._repeats(trial))
            self._refit()
        finally:
            self.close()
        return trial

    def run_outside_search(self, params: dict[str, float], kind: TrialKind, note: str) -> Trial:
        """Run one trial that Ax never sees (``quietframe check``): in the ledger, saved."""
        trial = self._new_trial(Proposal(None, params, kind))
        trial.note = note
        self.save()
        self.execute(trial, self._repeats(trial))
        return trial

    def _polish_and_confirm(self, budget: int, notify: ProgressCallback | None) -> None:
        polished = self.polish()
        if not polished.feasible:
            self.state.events.append(f"{now_iso()} polish: {polished.message}")
        self._notify(notify, self.confirm(polished), budget)

    # -- decision -----------------------------------------------------------------------------

    def recommend(self) -> dict[str, Any] | None:
        """The recommendation, by the rule below; ``None`` before any completed trial.

        The newest confirmed GA optimum polished for this Td (confirmations of another Td,
        from ``polish --confirm --target``, answer another question) is recommended when it
        met Td on the adapter and its measured vibration is no worse than the best observed
        feasible trial's by more than ``CONFIRM_NOISE_MARGIN`` combined standard errors;
        otherwise the best observed trial (the incumbent) is, and ``note`` says why. Where the
        prior models the sensor's noise the two are compared with its bias divided out
        (:meth:`_frame_vibrations`): the reading of a point beside Td may exceed that of a
        louder frame.
        """
        best = self.incumbent()
        if best is None:
            return None
        confirms = self._confirms_of_this_td(self.state.counted())
        chosen, note = best, "best observed trial"
        if confirms:
            confirm = confirms[-1]
            frame = self._frame_vibrations()
            (confirm_vib, confirm_sem), (best_vib, best_sem) = frame[confirm.index], frame[best.index]
            noise = float(np.hypot(confirm_sem, best_sem))
            if not is_feasible(confirm, self.td_s):
                note = (f"the GA optimum measured T = {confirm.mean['cycle_time_s']:.4f} s > Td; "
                        "recommending the best observed trial")
            elif confirm_vib <= best_vib + CONFIRM_NOISE_MARGIN * noise:
                chosen, note = confirm, "GA optimum on the final surrogate, confirmed on the adapter"
            else:
                note = "an observed trial measured less vibration than the GA optimum"
        predicted = chosen.predicted or self._predict(chosen.params)
        return {
            **chosen.params,
            "trial": chosen.index,
            "feasible": is_feasible(chosen, self.td_s),
            "note": note,
            "predicted": {"cycle_time": predicted["cycle_time"], "vibration": predicted["vibration"]},
            "measured": {"cycle_time": chosen.mean["cycle_time_s"], "vibration": chosen.mean["vibration"]},
        }

    def _frame_vibrations(self) -> dict[int, tuple[float, float]]:
        """Trial index → mean and standard error (m/s²) of each completed trial's vibration as
        measured, with the sensor noise's bias divided out where the surrogate's prior models it
        (the reading times ``φ_free/φ`` there: :meth:`TwoKernelGPR.noise_free`, docs/method.md
        §9.9)."""
        done = self.state.counted()
        share = np.ones(len(done))
        if len(done) >= 2:
            gp = self.surrogate()
            share = gp.noise_free().Y_train_[:, 1] / gp.Y_train_[:, 1]
        return {t.index: (t.mean["vibration"] * k, t.sem["vibration"] * k)
                for t, k in zip(done, share, strict=True)}

    def _predict(self, params: dict[str, float]) -> dict[str, float | None]:
        if len(self.state.counted()) < 2:
            return {"cycle_time": None, "vibration": None}
        mean, _ = self.surrogate().predict([[params["v"], params["a"], params["j"]]])
        return {"cycle_time": float(mean[0, 0]), "vibration": float(mean[0, 1])}
