"""Read-only queries of a campaign's ledger: feasibility, the incumbent, training data, recordings,
the physics priors and the surrogate fitted to them.

The ledger (:class:`agent.state.CampaignState`) is the one record of a campaign; the campaign
loop (:mod:`agent.campaign`), ``status`` and ``report`` all read it through these functions,
and none of them imports Ax (the surrogate's torch code is imported only when one is fitted).

The incumbent is the completed trial with the least vibration among those whose mean cycle
time meets Td; with none feasible, the one of least fused fitness (docs/method.md §6). "Least
vibration" is by the surrogate's posterior mean at the trials once the model phase has begun
(the surrogate is refitted after every completed trial, and the fit kept in the state), by
the measured means before: with a few percent of repeat noise, the least measured mean is as
often a lucky draw as a better trial (the winner's curse), while the posterior mean pools
each trial with its neighbours.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from adapters import Recording
from agent.config import Config, parse_config
from agent.state import CampaignError, CampaignState, Trial, load_recordings
from objectives.fitness import fused_fitness, vibration_range

if TYPE_CHECKING:  # torch: imported where a surrogate is fitted; scipy's signal and optimize
    # (the priors' fits): where priors are made. `status` on a stored fit needs neither.
    from agent.model.priors import CellEstimate, CycleTimePrior, VibrationPrior
    from agent.model.surrogate import TwoKernelGPR
    from agent.transfer import Transfer
    from objectives.backbone import AmplitudeLaw

log = logging.getLogger(__name__)
# Ours: a fit to this many trials or more starts its GPs from the last fit's hyperparameters,
# where one trial more moves the likelihood's optimum little (as the frame's, docs/method.md
# §9.2: agent.model.priors.FULL_FIT_UNTIL); a GP's fit then takes 1.25-3.5x less time.
WARM_START_FROM = 8


def is_feasible(trial: Trial, td_s: float) -> bool:
    """A completed trial whose mean cycle time meets the required cycle time Td."""
    return trial.status == "completed" and trial.mean["cycle_time_s"] <= td_s


def incumbent(state: CampaignState, td_s: float) -> Trial | None:
    """The best completed trial by the rule in this module's docstring (None before any)."""
    done = state.counted()
    if not done:
        return None
    feasible = [t for t in done if is_feasible(t, td_s)]
    if feasible:
        believed = believed_vibration(state)
        return min(feasible, key=lambda t: believed.get(t.index, t.mean["vibration"]))
    lo, hi = vibration_range([t.mean["vibration"] for t in done])
    return min(done, key=lambda t: fused_fitness(t.mean["cycle_time_s"], t.mean["vibration"], td_s, lo, hi))


def believed_vibration(state: CampaignState) -> dict[int, float]:
    """Trial index -> the surrogate's posterior-mean vibration there (m/s²), from the fit kept
    in ``state.model_fit``; empty unless that fit covers exactly the completed trials."""
    fit = state.model_fit or {}
    indices, means = fit.get("trials"), fit.get("vibration_mean")
    if indices is None or means is None or indices != [t.index for t in state.counted()]:
        return {}
    return dict(zip(indices, means, strict=True))


def load_campaign_config(state: CampaignState, source: str) -> Config:
    """The config a state file was started with."""
    return parse_config(state.config, source)


def training_data(state: CampaignState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Completed trials as ``X`` (n, 3) in mm/s, mm/s², mm/s³ and ``Y``, ``Yvar`` (n, 2).

    ``Y`` columns are mean cycle time (s) and mean vibration (m/s²); ``Yvar`` the squared
    standard errors of those means.
    """
    done = state.counted()
    X = np.array([[t.params["v"], t.params["a"], t.params["j"]] for t in done]).reshape(-1, 3)
    Y = np.array([[t.mean["cycle_time_s"], t.mean["vibration"]] for t in done]).reshape(-1, 2)
    sem = np.array([[t.sem["cycle_time_s"], t.sem["vibration"]] for t in done]).reshape(-1, 2)
    return X, Y, sem**2


def trial_recordings(
    state: CampaignState, state_path: str | Path, cache: dict[int, list[Recording]] | None = None
) -> list[list[Recording]]:
    """The repeats of every completed trial (one list per trial, ledger order), from ``cache``
    or from beside the state file."""
    out: list[list[Recording]] = []
    for trial in state.counted():
        if cache is not None and trial.index in cache:
            out.append(cache[trial.index])
            continue
        if trial.recordings is None:
            raise CampaignError(f"{state_path}: trial {trial.index} has no recordings; the physics "
                                "surrogate identifies the cell and the frame from them")
        try:
            recordings = load_recordings(state_path, trial.recordings)
        except (OSError, ValueError, KeyError) as exc:
            raise CampaignError(f"{state_path}: cannot read the recordings of trial {trial.index} "
                                f"({trial.recordings.path}): {exc}") from None
        if cache is not None:
            cache[trial.index] = recordings
        out.append(recordings)
    return out


def describe_measurement(name: str, configured: float, value: float, sd: float) -> str:
    """``[cell]``'s value against the measured one, e.g. ``stroke 457 mm vs 512 ± 2 mm`` (the
    warning and ``status`` say it alike); ``name`` one of ``stroke_mm``, ``dwell_s``,
    ``y_span_mm`` (:func:`agent.model.priors.identify_cell`). Here, not with the priors, so
    that ``status`` says it without importing them (and scipy's fits)."""
    if name == "dwell_s":
        return f"dwell {1e3 * configured:.0f} ms vs {1e3 * value:.0f} ± {1e3 * sd:.0f} ms"
    label = {"stroke_mm": "stroke", "y_span_mm": "Y span"}[name]
    return f"{label} {configured:.0f} mm vs {value:.0f} ± {sd:.0f} mm"


# Ours: a mode's rocking axis is named when it lies within this distance of the path's origin, m:
# a frame a few metres tall. Farther, the moment's share of the drive is too small to place an
# axis (the rocking cell's translating mode reads 8–19 m from 8 trials): a translation.
ROCKING_AXIS_MAX_M = 5.0


def describe_mode_drive(modes: list[dict[str, float]]) -> str:
    """The per-mode drive of ``state.cell["mode_drive"]`` in words (docs/method.md §9.11): each
    mode's ``a_Y + κ_m·a_Z``, and where its drive's moment places a rocking axis, the axis's
    height against the path's origin (``b_Y/b_W``: a rigid rotation about an axis at height ``z_c``
    is driven by ``φ_Y·a_Y + φ_Z·a_Z`` with ``φ_Y = 1 − z/z_c``, ``φ_Z = (y − y_c)/z_c``, so
    ``b_W = b_Y/z_c``)."""
    parts = []
    for mode in modes:
        b_y, b_z, b_w = mode["a_Y"], mode["a_Z"], mode["w_per_m"]
        kappa = b_z / b_y if b_y else math.inf
        text = f"{mode['freq_hz']:.1f} Hz a_Y {'+' if kappa >= 0 else '−'} {abs(kappa):.2f}·a_Z"
        if b_w and abs(b_y / b_w) < ROCKING_AXIS_MAX_M:
            height = b_y / b_w
            side = "above" if height > 0 else "below"
            text += f", rocking about an axis {abs(height):.1f} m {side} the path's origin"
        parts.append(text)
    return "; ".join(parts)


def cell_summary(cell: dict[str, Any]) -> str:
    """``[cell]`` against the cell the trials measure (``state.cell``), one line of plain text,
    for ``status`` and the report: every measured quantity against the configured one, the
    verdict, the vertical drive, when the frame's main mode is not linear its law, and when the
    frame IMU's noise enters the vibration prior its RMS (docs/method.md §9.9)."""
    parts = [describe_measurement(name, cell["configured"][name], m["value"], m["sd"])
             for name, m in cell["measured"].items()]
    verdict = ("differs from the config's [cell]; the prior uses the measured one" if cell["mismatches"]
               else "as configured")
    z_gain = cell.get("z_gain")  # absent in states written before the vertical drive was fitted
    sign = "+" if (z_gain or 0.0) >= 0 else "−"
    drive = "" if z_gain is None else f"; frame driven by a_Y {sign} {abs(z_gain):.2f}·a_Z"
    if cell.get("mode_drive"):  # absent in states written before the per-mode drive was fitted
        drive = f"; frame modes driven each by its own mix: {describe_mode_drive(cell['mode_drive'])}"
    law = cell.get("frame_law")  # absent in states written before the ringing was read
    nonlinear = f"; main frame mode not linear: {law['summary']}" if law and law["significant"] else ""
    noise = cell.get("sensor_noise")  # absent in states written before the noise was read
    noisy = (f"; frame IMU noise {noise['rms_m_s2']:.3g} m/s² RMS, modelled in the index" if noise else "")
    measured = ", ".join(parts) or "not yet measured"
    return f"cell, configured vs measured: {measured} — {verdict}{drive}{nonlinear}{noisy}"


@dataclass(frozen=True)
class Priors:
    """The physics priors of a campaign's surrogate and the cell they model (any may be None),
    with the main frame mode's amplitude law: the one the vibration prior integrates, else its
    ringing's (:func:`~agent.model.priors.frame_amplitude_law`), which did not pass the gate."""

    cycle_time: CycleTimePrior | None
    vibration: VibrationPrior | None
    cell: CellEstimate | None
    frame_law: AmplitudeLaw | None = None
    # The state's record of the last multi-start frame fit, this one's or an earlier one's
    # (agent.model.priors.frame_start).
    frame_multistart: dict[str, Any] | None = None


def physics_priors(
    state: CampaignState, source: str = "<state>", recordings: dict[int, list[Recording]] | None = None
) -> Priors:
    """The priors ``[campaign] surrogate`` asks for (:mod:`agent.model.priors`).

    ``"cycle_time"``: the analytic cycle time of the configured cell. ``"physics"``: the cell
    identified from the trials first (stroke, dwell, Y span: :func:`~agent.model.priors.
    identify_cell`), then that cell's time law and the frame model identified from the
    recordings, read from beside the state file ``source`` unless ``recordings`` (trial index
    -> repeats, filled as read) holds them. Between two full fits the frame's fit starts from
    the state's last multi-start fit (``state.cell["frame_multistart"]``, :func:`~agent.model.
    priors.frame_start`). Without readable recordings, or when they do not show the frame, there
    is no vibration prior (logged as a warning).
    """
    from agent.model.priors import (
        CycleTimePrior,
        VibrationPrior,
        cycle_time_prior_for,
        frame_amplitude_law,
        frame_start,
        identify_cell,
        multistart_record,
    )

    config = load_campaign_config(state, source)
    if config.campaign.surrogate != "physics":
        return Priors(cycle_time_prior_for(config), None, None)
    X, Y, Yvar = training_data(state)
    try:
        per_trial = trial_recordings(state, source, recordings)
    except CampaignError as exc:  # recordings gone: the configured cell, no vibration prior
        log.warning("%s: no vibration prior this time (%s); the vibration GP goes without", source, exc)
        return Priors(cycle_time_prior_for(config), None, None)
    cell = identify_cell(config.cell, X, Y[:, 0], np.sqrt(Yvar[:, 0]), per_trial)
    multistart = (state.cell or {}).get("frame_multistart")
    try:
        start = frame_start(multistart, len(X))
    except ValueError as exc:  # a hand-edited state: fit afresh, and record that fit
        log.warning("%s: %s; the frame fit multi-starts", source, exc)
        start = multistart = None
    try:
        vibration = VibrationPrior.identify(cell, per_trial, X, Y[:, 1], start_frame=start)
    except ValueError as exc:  # too little motion in them
        log.warning("%s: no vibration prior this time (%s); the vibration GP goes without", source, exc)
        vibration = None
    law = None if vibration is None else vibration.amplitude_law
    identified = None if vibration is None else vibration.identified_frame or vibration.frame
    if vibration is not None and law is None:  # the ringing the prior read, for the state's record
        law = frame_amplitude_law(identified.modes[vibration.law_mode], per_trial)
    if identified is not None and start is None:
        multistart = multistart_record(identified, len(X))
    return Priors(CycleTimePrior.from_estimate(cell), vibration, cell, law, multistart)


def fit_surrogate(
    state: CampaignState, source: str = "<state>", recordings: dict[int, list[Recording]] | None = None,
    priors: Priors | None = None, transfer: Transfer | None = None,
) -> TwoKernelGPR:
    """The two-kernel GPR surrogates fitted to a campaign's completed trials (docs/method.md §5),
    with the :func:`physics_priors` of its config (or ``priors``). The fitted GP keeps each
    prior only where it predicts the trials no worse than the plain GP (:class:`~agent.
    surrogate.TwoKernelGPR`, ``prior_choice_``); between two full fits it reuses the last full
    fit's choice (:func:`reused_choice`) instead of fitting the GPs it would compare with. A
    campaign started ``--from`` earlier ones, which compares at every fit, gets
    the better of that GP and the earlier campaigns' priors (:meth:`agent.transfer.Transfer.
    better_of`): the model the campaign proposed with, for ``status`` and ``report`` too.
    ``transfer`` is that campaign's :class:`~agent.transfer.Transfer` when already open
    (default: opened from the state's ``provenance``)."""
    from agent.model.surrogate import TwoKernelGPR
    from agent.transfer import Transfer

    config = load_campaign_config(state, source)
    X, Y, Yvar = training_data(state)
    priors = priors or physics_priors(state, source, recordings)
    transfer = transfer or Transfer.of_state(state, source)
    choice = start = None
    if transfer is None:  # the transfer compares the priors' predictive densities at every fit
        try:
            choice = reused_choice((state.model_fit or {}).get("choice"), len(X))
        except ValueError as exc:  # a hand-edited state: compare afresh, and record that choice
            log.warning("%s: %s; the model choice is made afresh", source, exc)
        try:
            start = warm_start((state.model_fit or {}).get("hyperparameters"), len(X))
        except ValueError as exc:
            log.warning("%s: %s; the GPs are fitted from their initial values", source, exc)
    gp = TwoKernelGPR(config.search.bounds(), seed=config.campaign.seed, cycle_time_prior=priors.cycle_time,
                      vibration_prior=priors.vibration, keep_priors=choice, warm_start=start).fit(X, Y, Yvar)
    return gp if transfer is None else transfer.better_of(gp, X, Y, Yvar, priors)


def exploring_surrogate(state: CampaignState, gp: TwoKernelGPR, source: str = "<state>") -> TwoKernelGPR:
    """The surrogate of a campaign's completed trials with the cycle-time prior its surrogate
    ``gp`` uses (already chosen: not compared again) but no vibration prior, the vibration GP
    learning from the data alone: the exploring proposals' (``[campaign] explore_every``,
    docs/method.md §9.6)."""
    from agent.model.surrogate import TwoKernelGPR

    config = load_campaign_config(state, source)
    X, Y, Yvar = training_data(state)
    prior = gp.cycle_time_prior_
    return TwoKernelGPR(config.search.bounds(), seed=config.campaign.seed, cycle_time_prior=prior,
                        keep_priors={"cycle_time": True}).fit(X, Y, Yvar)


def reused_choice(last_choice: Mapping[str, Any] | None, n_trials: int) -> dict[str, bool] | None:
    """The model choice the fit to ``n_trials`` trials reuses (``TwoKernelGPR(keep_priors=)``):
    that of ``last_choice``, the state's record of the last full fit's choice (``state.model_fit
    ["choice"]``, :func:`choice_record`: ``{"trials": m, output: bool, ...}``, True where the
    output kept its prior), between two full fits (:func:`~agent.model.priors.reused_record`; a
    malformed record is a one-line ValueError)."""
    from agent.model.priors import reused_record
    from agent.model.surrogate import OUTPUTS

    def read(record: Mapping[str, Any]) -> dict[str, bool]:
        kept = {name: record[name] for name in OUTPUTS if name in record}
        if not all(isinstance(keep, bool) for keep in kept.values()):
            raise TypeError(f"not true or false: {kept}")
        return kept

    return reused_record(last_choice, n_trials, "model_fit.choice",
                         "{trials: int, cycle_time: bool, vibration: bool}", read)


def warm_start(last: Any, n_trials: int) -> dict[str, dict[str, list[float]]] | None:
    """The hyperparameters the GPs of the fit to ``n_trials`` trials start from
    (``TwoKernelGPR(warm_start=)``), read from ``last``, the state's record of the last fit
    (``state.model_fit["hyperparameters"]``, :func:`hyperparameter_record`): from
    :data:`WARM_START_FROM` trials on, its fitted ones when it fitted fewer trials, and the
    ones it started from when it fitted as many (a campaign resumed there repeats that fit:
    every fit is a function of the ledger); otherwise None, the initial values.

    Raises
    ------
    ValueError
        A record that is not of that form (a hand-edited state), in one line.
    """
    if not last:
        return None
    try:
        m = int(last["trials"])
        record = last["fitted"] if m < n_trials else last["start"] if m == n_trials else None
        start = None if record is None else {
            str(role): {str(name): [float(x) for x in values] for name, values in params.items()}
            for role, params in record.items()}
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        form = "{trials: int, start: null or H, fitted: H} with H = {role: {name: [float, ...]}}"
        raise ValueError(f"model_fit.hyperparameters is not {form} ({type(exc).__name__}: {exc})") from None
    if start is not None and not all(np.isfinite(x) for params in start.values()
                                     for values in params.values() for x in values):
        raise ValueError("model_fit.hyperparameters holds a value that is not finite")
    return start if n_trials >= WARM_START_FROM and start else None


def hyperparameter_record(gp: TwoKernelGPR, n_trials: int, last: Any) -> dict[str, Any]:
    """The state's record of the hyperparameters of ``gp``, fitted to ``n_trials`` trials
    (:func:`warm_start`): those it started from, and those it fitted over the last record's
    (``last``; a GP not fitted this time, such as the plain one that a full fit compares with,
    keeps its last fit's). A malformed ``last`` is not carried over."""
    try:
        carried = dict(last["fitted"]) if last else {}
    except (KeyError, TypeError, ValueError):
        carried = {}
    return {"trials": n_trials, "start": gp.warm_start and dict(gp.warm_start),
            "fitted": {**carried, **gp.raw_hyperparameters_}}


def choice_record(gp: TwoKernelGPR, n_trials: int) -> dict[str, Any] | None:
    """The state's record of the model choice of ``gp``, fitted to ``n_trials`` trials, when it
    compared the models (:func:`reused_choice`); None when it reused a choice or made none."""
    compared = {name: bool(choice["prior"]) for name, choice in gp.prior_choice_.items()
                if choice is not None and "lpd_prior" in choice}
    return {"trials": n_trials, **compared} if compared else None
