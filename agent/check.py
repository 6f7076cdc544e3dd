"""``quietframe check``: does the cell still behave as the campaign's model predicts?

After maintenance, a loosened bolt or a new payload the frame may no longer be the one the
campaign learned. The check re-measures the recommendation, plus ``extra_points`` informative
points near it, and compares every measured mean with the surrogate's predictive interval
there (docs/method.md §11):

    interval = μ(x) ± z·√(σ²(x) + SEM²)          cycle time (normal posterior)
    interval = exp(m(x) ± z·√(s²(x) + (SEM/A)² + δ²(x)))  vibration, physics prior (log-normal)

``σ``, ``s`` the surrogate's posterior spread at ``x`` (latent), ``SEM`` the check trial's own
standard error (the noise of this one measurement), ``δ`` the change of ``log φ`` when the
identified main mode moves by :data:`FRAME_ACCURACY`, ``z`` the two-sided normal quantile that
gives the ``m`` values compared a joint level of :data:`CHECK_LEVEL` (Bonferroni); each
interval is at least ±:data:`MIN_RELATIVE_HALF_WIDTH` of the prediction wide. The cell passes
when every measured value lies inside its interval; the verdict names the quantity that left
it and by how much.

The informative points are the ones where a moved frame would show most: among
:data:`CANDIDATES` points drawn around the recommendation (σ = :data:`CANDIDATE_SPREAD` of the
box) and the campaign's own trials, those whose predicted vibration changes most, against its
spread, when the identified main mode moves by :data:`PROBE_SHIFT` up and down
(:func:`informative_points`), at least :data:`MIN_SEPARATION` apart. (The points where the
model knows least were tried first: there an unchanged cell also leaves the interval, one
seed in ten of the benchmark. Near the recommendation alone, a mode moved down changed the
vibration by less than the interval's width on one seed in ten.) Check trials go
into the ledger (kind ``"check"``) but not into the model's data nor the budget: the model
stays the one being checked.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.stats import norm

from agent.model.priors import VibrationPrior
from agent.state import CampaignError, now_iso
from objectives.frame import ModalFrame

if TYPE_CHECKING:
    from adapters import Adapter
    from agent.campaign import Campaign
    from agent.model.surrogate import TwoKernelGPR

# Ours: the probability that an unchanged cell passes, for the check as a whole: with m values
# compared (2 per trial), each gets the interval of level 1 − (1 − CHECK_LEVEL)/m (Bonferroni).
# At 95 % per value, 2 trials × 2 quantities flagged an unchanged cell on 1 seed in 10.
CHECK_LEVEL = 0.95
# Ours: candidates for the informative points, and their spread around the recommendation in
# the unit cube of the search box: near enough to test the model where it is used.
CANDIDATES = 64
CANDIDATE_SPREAD = 0.05
# Ours: informative points (and the recommendation) at least this far apart in the unit cube.
MIN_SEPARATION = 0.03
# Ours: the informative points are where the main mode moved by this fraction, up or down,
# changes the predicted vibration most (the 10 % the check is asked to catch).
PROBE_SHIFT = 0.10
# Ours: how well the identified main mode's frequency is known: one to five trials place the
# simulated modes within 1-3 % (docs/method.md §9.2, §11.2).
FRAME_ACCURACY = 0.02
# Ours: a trial's relative standard error of the vibration before it is measured (4 repeats on
# the simulated cell: 0.5-2 %), so that a candidate the GP is certain about does not score ∞.
NOMINAL_LOG_NOISE = 0.01
# Ours: the least half-width of an interval, relative to the prediction: a change smaller than
# the 5 % the figure of merit resolves (docs/method.md §10) is not worth a new campaign, and a
# surrogate that has seen the recommendation measured can be narrower than that.
MIN_RELATIVE_HALF_WIDTH = {"cycle_time": 0.001, "vibration": 0.05}
OUTPUT_KEYS = {"cycle_time": "cycle_time_s", "vibration": "vibration"}
UNITS = {"cycle_time": "s", "vibration": "m/s²"}


@dataclass(frozen=True)
class Comparison:
    """One measured quantity of one check trial against the model's predictive interval.

    ``predicted`` is the posterior mean; ``low``/``high`` the interval (same unit as the
    quantity: s or m/s²); ``outside`` how far the measured value lies beyond the interval's
    nearer end (0 inside, signed: positive above).
    """

    trial: int
    role: str
    quantity: str
    measured: float
    predicted: float
    low: float
    high: float

    @property
    def outside(self) -> float:
        return self.measured - self.high if self.measured > self.high else min(self.measured - self.low, 0.0)

    @property
    def inside(self) -> bool:
        return self.outside == 0.0

    def phrase(self) -> str:
        """``vibration at the recommendation (trial 21): 1.42 m/s², 0.38 m/s² (+36 %) above its
        predictive interval 0.96–1.04``."""
        unit = UNITS[self.quantity]
        side = "above" if self.outside > 0 else "below"
        relative = 100.0 * self.outside / self.predicted
        return (f"{self.quantity.replace('_', ' ')} at the {self.role} (trial {self.trial}): "
                f"{self.measured:.4g} {unit}, {abs(self.outside):.3g} {unit} ({relative:+.0f} %) {side} its "
                f"predictive interval {self.low:.4g}–{self.high:.4g}")


@dataclass(frozen=True)
class CheckResult:
    """The verdict of one check: every comparison, and the one line people read."""

    at: str
    comparisons: tuple[Comparison, ...]
    errors: tuple[str, ...]

    @property
    def passed(self) -> bool | None:
        """True: every value inside; False: one left its interval; None: nothing measured."""
        if not self.comparisons:
            return None
        return all(c.inside for c in self.comparisons)

    def line(self) -> str:
        """The verdict in one line."""
        if self.passed is None:
            return f"check: nothing measured ({'; '.join(self.errors) or 'no trial completed'})"
        trials = sorted({c.trial for c in self.comparisons})
        if self.passed:
            return (f"check: the cell behaves as the model predicts: {len(trials)} trial(s), every "
                    f"cycle time and vibration inside its predictive interval ({100 * CHECK_LEVEL:.0f} % "
                    "jointly)")
        worst = max((c for c in self.comparisons if not c.inside),
                    key=lambda c: abs(c.outside) / max(c.high - c.low, 1e-12))
        others = sum(not c.inside for c in self.comparisons) - 1
        more = f" (and {others} more outside)" if others else ""
        return f"check: the cell no longer behaves as the model predicts: {worst.phrase()}{more}"

    def as_record(self) -> dict[str, Any]:
        """Plain JSON data for the state file (``checks``) and ``--json``."""
        return {"at": self.at, "passed": self.passed, "line": self.line(), "joint_level": CHECK_LEVEL,
                "comparisons": [{**asdict(c), "inside": c.inside, "outside": c.outside}
                                for c in self.comparisons],
                "errors": list(self.errors)}


def informative_points(gp: TwoKernelGPR, centre: np.ndarray, n_points: int, seed: int = 0) -> np.ndarray:
    """The ``n_points`` candidates where a moved frame would show most clearly.

    The candidates are :data:`CANDIDATES` points drawn around ``centre`` and the trials the
    surrogate was fitted to: there it is surest of the vibration (it measured it), and one of
    them often sits where a mode's move changes the response most (on a resonance's flank),
    which the neighbourhood of a low-vibration recommendation rarely does.

    With the physics prior, a candidate's score is how much the predicted vibration changes
    when the identified frame's main mode moves by :data:`PROBE_SHIFT` up *and* down (the
    smaller of the two), in units of the predicted log-vibration's spread there:
    ``min_± |log φ_±(x) − log φ(x)| / s(x)``; so one point shows a move either way. Without
    it, the score is ``1/s(x)`` (where the model is surest, a change is plainest). The spread
    ``s`` includes :data:`NOMINAL_LOG_NOISE`.

    Parameters
    ----------
    gp : TwoKernelGPR
        The fitted surrogate.
    centre : ndarray of shape (3,)
        The recommendation ``(v, a, j)``, mm/s, mm/s², mm/s³.
    n_points : int
        How many points (0 gives an empty array).
    seed : int
        Seed of the candidates.

    Returns
    -------
    ndarray of shape (n_points, 3)
        In the search box, best score first, each at least :data:`MIN_SEPARATION` (unit cube)
        from the centre and from each other.
    """
    lo, span = gp.bounds_[0], gp.bounds_[1] - gp.bounds_[0]
    unit_centre = (np.asarray(centre, dtype=float) - lo) / span
    rng = np.random.default_rng(seed)
    cloud = np.clip(unit_centre + CANDIDATE_SPREAD * rng.standard_normal((CANDIDATES, 3)), 0.0, 1.0)
    unit = np.vstack([cloud, (gp.X_train_ - lo) / span])
    X = lo + unit * span
    mean, std = gp.predict(X)
    spread = np.sqrt(np.log1p((std[:, 1] / np.maximum(mean[:, 1], 1e-12)) ** 2) + NOMINAL_LOG_NOISE**2)
    prior = gp.vibration_prior_
    if isinstance(prior, VibrationPrior):
        spread = np.hypot(spread, frame_uncertainty(gp, X))
        log_phi = np.log(prior(X))
        change = np.min([np.abs(np.log(_moved(prior, 1 + sign * PROBE_SHIFT)(X)) - log_phi)
                         for sign in (-1, 1)], axis=0)
        score = change / spread
    else:
        score = 1.0 / spread
    chosen: list[np.ndarray] = [unit_centre]
    for k in np.argsort(-score):
        if len(chosen) > n_points:
            break
        if min(np.linalg.norm(unit[k] - c) for c in chosen) >= MIN_SEPARATION:
            chosen.append(unit[k])
    return lo + np.array(chosen[1:]).reshape(-1, 3) * span


def _moved(prior: VibrationPrior, scale: float) -> VibrationPrior:
    """``prior`` with its frame's main mode (highest resonance peak ``|g|/2ζ``; with an amplitude
    law, the law's mode) at ``scale`` × its frequency, and the law's frequencies with it."""
    modes = list(prior.frame.modes)
    main = prior.frame.main_mode if prior.amplitude_law is None else prior.law_mode
    modes[main] = replace(modes[main], freq_hz=modes[main].freq_hz * scale)
    law = prior.amplitude_law
    if law is not None:
        law = replace(law, freq_hz=tuple(f * scale for f in law.freq_hz))
    return replace(prior, frame=ModalFrame(tuple(modes)), amplitude_law=law)


def frame_uncertainty(gp: TwoKernelGPR, X: np.ndarray) -> np.ndarray:
    """How much the predicted log-vibration at ``X`` (n, 3) moves when the identified main mode
    moves by :data:`FRAME_ACCURACY`, shape (n,); zeros without a physics prior. The GP's own
    spread does not hold this: away from the trials a steep φ turns a 2 % frequency error into
    a much larger vibration error."""
    prior = gp.vibration_prior_
    if not isinstance(prior, VibrationPrior):
        return np.zeros(len(X))
    log_phi = np.log(prior(X))
    return np.max([np.abs(np.log(_moved(prior, 1 + sign * FRAME_ACCURACY)(X)) - log_phi)
                   for sign in (-1, 1)], axis=0)


def interval_z(n_values: int) -> float:
    """The two-sided normal quantile that gives ``n_values`` intervals a joint level of
    :data:`CHECK_LEVEL` (Bonferroni)."""
    return float(norm.ppf(1 - (1 - CHECK_LEVEL) / (2 * max(n_values, 1))))


def predictive_interval(
    gp: TwoKernelGPR, x: np.ndarray, measured_sem: dict[str, float], z: float
) -> dict[str, tuple[float, float, float]]:
    """The model's mean and ``±z`` interval of each quantity at ``x`` (3,), widened by the check
    trial's own standard errors and, with the physics prior, by :func:`frame_uncertainty`:
    ``{quantity: (mean, low, high)}``."""
    mean, std = gp.predict(np.asarray(x, dtype=float)[None, :])
    out = {}
    m_t, s_t = float(mean[0, 0]), math.hypot(float(std[0, 0]), measured_sem["cycle_time_s"])
    out["cycle_time"] = (m_t, m_t - z * s_t, m_t + z * s_t)
    m_a, s_a, sem_a = float(mean[0, 1]), float(std[0, 1]), measured_sem["vibration"]
    if gp.vibration_prior_ is not None:  # log-normal: its log's moments from mean and spread
        var_log = math.log1p((s_a / m_a) ** 2)
        mu_log = math.log(m_a) - var_log / 2
        frame = float(frame_uncertainty(gp, np.asarray(x, dtype=float)[None, :])[0])
        s_log = math.sqrt(var_log + (sem_a / m_a) ** 2 + frame**2)
        out["vibration"] = (m_a, math.exp(mu_log - z * s_log), math.exp(mu_log + z * s_log))
    else:
        s = math.hypot(s_a, sem_a)
        out["vibration"] = (m_a, m_a - z * s, m_a + z * s)
    floor = MIN_RELATIVE_HALF_WIDTH
    return {name: (m, min(low, m * (1 - floor[name])), max(high, m * (1 + floor[name])))
            for name, (m, low, high) in out.items()}


def adapter_elsewhere(adapter: Mapping[str, Any]) -> Callable[[dict[str, Any]], Adapter]:
    """An adapter factory for :class:`~agent.campaign.Campaign` that reaches the cell through
    another ``[adapter]`` table (``check --config``: the campaign's own may not reach it now)."""
    from adapters import load_adapter

    return lambda config: load_adapter({**config, "adapter": dict(adapter)})


def run_check(campaign: Campaign, extra_points: int = 1) -> CheckResult:
    """Re-measure the recommendation and ``extra_points`` informative points; judge; save.

    The trials run on ``campaign``'s adapter (recorded as kind ``"check"``), the verdict is
    appended to ``state.checks`` and the state saved.

    Raises
    ------
    CampaignError
        The campaign has no recommendation yet (run it to its end first).
    """
    state = campaign.state
    rec = state.recommendation
    if rec is None:
        raise CampaignError(f"{campaign.state_path}: no recommendation yet; run the campaign to its "
                            "end before checking it")
    gp = campaign.surrogate()
    centre = np.array([rec["v"], rec["a"], rec["j"]], dtype=float)
    seed = campaign.config.campaign.seed + len(state.trials)
    points = [("recommendation", centre)] + [
        ("informative point", x) for x in informative_points(gp, centre, extra_points, seed=seed)]
    comparisons, errors = [], []
    z = interval_z(len(OUTPUT_KEYS) * len(points))
    for role, x in points:
        params = dict(zip(("v", "a", "j"), map(float, x), strict=True))
        trial = campaign.run_outside_search(params, "check", f"check: {role}")
        if trial.status != "completed":
            errors.append(f"trial {trial.index}: {trial.error}")
            continue
        for quantity, (mean, low, high) in predictive_interval(gp, x, trial.sem, z).items():
            comparisons.append(Comparison(trial.index, role, quantity, trial.mean[OUTPUT_KEYS[quantity]],
                                          mean, low, high))
    result = CheckResult(now_iso(), tuple(comparisons), tuple(errors))
    state.checks.append(result.as_record())
    state.events.append(f"{result.at} {result.line()}")
    campaign.save()
    campaign.close()
    return result
