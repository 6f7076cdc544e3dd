"""Start a campaign from earlier ones: ``quietframe run new.toml --state new.json --from old.json``.

A sister cell, a new payload or a stiffened frame is not a new problem: the earlier campaign's
surrogate and identified frame are a strong prior for it (docs/method.md §11). The transfer
works through the priors the campaign already has:

1. **No new trial yet**: the first trial is the GA optimum (:func:`agent.polish.polish`, the new
   Td, the new box) of the *transferred model*: the new cell's analytic cycle time and, as
   vibration, the earlier campaign's final posterior mean (same robot program in ``[cell]``)
   or the earlier identified frame driven by the new program's motion (another program).
2. **One new trial**: the frame identified from its recordings (one trial's repeats place the
   main mode within a few per cent on the simulated cells) driven with the earlier campaign's
   vertical drive ``κ`` (one trial cannot fit it), times the earlier campaign's learned ratio
   of measured to modelled vibration (same robot program), scaled to the trial's measured
   vibration, and the time law shifted by its cycle-time residual; again the GA optimum.
3. **From two new trials**: the campaign's own physics surrogate; from
   :data:`~agent.model.surrogate.MIN_TRIALS_FOR_CHOICE` trials each earlier campaign's prior
   (:class:`TransferredPrior`, scaled by the vibration GP's constant mean, i.e. by a factor the
   new trials fit) is a candidate beside it, and the one whose GP predicts the new trials best
   by leave-one-out log predictive density wins (the prior-or-plain choice of
   :class:`~agent.model.surrogate.TwoKernelGPR` is made inside each). An earlier campaign that does
   not describe the new cell loses that comparison and the campaign goes on as it would have:
   an unrelated ``--from`` spends the first trial on a wrong guess, and the next ones on the
   cell's own model instead of on Sobol points.

The state records each source (``provenance``): for provenance its path, the sha256 of its
state file, its trials, Td and recommendation; and, in ``data``, what the transfer uses of it
(its config, completed trials' means and standard errors, and the physics priors identified
from its recordings), so that the new campaign resumes, polishes, checks and reports with
the earlier state file moved or gone, and sees the same source every time.
"""

from __future__ import annotations

import contextlib
import hashlib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adapters import Recording
from agent.config import Config, ConfigError, parse_config
from agent.model.priors import CellEstimate, CycleTimePrior, VibrationPrior
from agent.state import CampaignState, StateError, load_state
from objectives.backbone import AmplitudeLaw
from objectives.cell_fit import ProfileFilter
from objectives.frame import ModalFrame
from objectives.path import DoorPath

if TYPE_CHECKING:
    from agent.ledger import Priors
    from agent.model.surrogate import TwoKernelGPR

# Ours: from this many new trials the campaign's own surrogate (two trials fit a GP) proposes.
MODEL_FROM_TRIALS = 2
# Ours: the cycle time's spread about the time law before the campaign's GP exists, s: the
# measured cycle time's resolution (agent.measure.SEM_FLOOR); a hard Td binds the optimum, and
# without a margin half the proposals would miss Td by a hair.
CYCLE_TIME_SD_S = 5e-4
# The [cell] keys that define the robot program's motion: equal ones mean the earlier
# surrogate's (v, a, j) -> vibration map is about the same motion.
MOTION_KEYS = ("path_mm", "blend_radius_mm", "dwell_s", "n_cycles")


def sha256_of(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


@dataclass(frozen=True)
class Source:
    """One earlier campaign given with ``--from``: what the transfer needs of it.

    The new campaign's state keeps all of it (:meth:`record`, in ``provenance``), so that the
    campaign resumes, polishes and checks after the earlier state file is moved or deleted; the
    file's path and sha256 stay for provenance only.

    Attributes
    ----------
    path : Path
        Its state file (absolute), when it was read.
    sha256 : str
        Of the state file's bytes when read.
    config : Config
        The earlier campaign's config.
    trials : tuple of int
        Ledger indices of its completed trials, the rows of ``X``, ``Y``, ``Yvar``.
    X : ndarray of shape (n, 3)
        Their ``(v, a, j)``, mm/s, mm/s², mm/s³.
    Y, Yvar : ndarray of shape (n, 2)
        Their mean cycle time (s) and vibration (m/s²), and those means' squared standard errors.
    cycle_time, vibration : prior or None
        The physics priors its surrogate is fitted with (:func:`agent.ledger.physics_priors`:
        identified from its recordings when it was read).
    recommendation : dict or None
        Its final recommendation's ``v``, ``a``, ``j``.
    """

    path: Path
    sha256: str
    config: Config
    trials: tuple[int, ...]
    X: NDArray[np.float64]
    Y: NDArray[np.float64]
    Yvar: NDArray[np.float64]
    cycle_time: CycleTimePrior | None
    vibration: VibrationPrior | None
    recommendation: dict[str, float] | None

    @classmethod
    def load(cls, path: str | Path) -> Source:
        """Read a state file as a source (recordings verified; at least 2 completed trials)."""
        from agent.ledger import load_campaign_config, physics_priors, training_data

        resolved = Path(path).resolve()
        state = load_state(resolved)
        done = state.counted()
        if len(done) < 2:
            raise StateError(f"--from {path}: {len(done)} completed trial(s); an earlier campaign needs 2 "
                             "to transfer anything")
        priors = physics_priors(state, str(resolved))
        rec = state.recommendation
        return cls(resolved, sha256_of(resolved), load_campaign_config(state, str(resolved)),
                   tuple(t.index for t in done), *training_data(state), priors.cycle_time, priors.vibration,
                   {k: float(rec[k]) for k in ("v", "a", "j")} if rec else None)

    def record(self) -> dict[str, Any]:
        """Its provenance entry for the state file (plain JSON): a summary, and in ``data``
        everything :meth:`from_record` needs."""
        data = {"config": self.config.as_plain(), "trials": list(self.trials), "X": self.X.tolist(),
                "Y": self.Y.tolist(), "Yvar": self.Yvar.tolist(),
                "cycle_time_prior": None if self.cycle_time is None else self.cycle_time.as_options(),
                "vibration_prior": None if self.vibration is None else _vibration_record(self.vibration)}
        return {"kind": "campaign", "path": str(self.path), "sha256": self.sha256, "trials": len(self.trials),
                "td_s": self.config.objective.cycle_time_max_s, "recommendation": self.recommendation,
                "data": data}

    @classmethod
    def from_record(cls, record: dict[str, Any], state_path: str | Path) -> Source:
        """The inverse of :meth:`record`.

        Raises
        ------
        StateError
            The entry is incomplete or malformed (named with ``state_path`` and its source).
        """
        from agent.campaign import describe_error

        where = f"{state_path}: the copy of --from {record.get('path')}"
        if "data" not in record:
            raise StateError(f"{where} is missing (the state was written by an older quietframe); start a "
                             "new campaign from the earlier one")
        try:
            data = record["data"]
            arrays = [np.asarray(data[k], dtype=float).reshape(-1, n)
                      for k, n in (("X", 3), ("Y", 2), ("Yvar", 2))]
            if len({len(a) for a in arrays} | {len(data["trials"])}) != 1:
                raise ValueError("X, Y, Yvar and trials differ in length")
            time_law = data["cycle_time_prior"]
            vibration = data["vibration_prior"]
            return cls(Path(record["path"]), str(record["sha256"]), parse_config(data["config"], where),
                       tuple(int(i) for i in data["trials"]), *arrays,
                       None if time_law is None else CycleTimePrior.from_options(time_law),
                       None if vibration is None else _vibration_from_record(vibration),
                       record.get("recommendation"))
        except ConfigError as exc:
            raise StateError(str(exc)) from None
        except (KeyError, TypeError, ValueError) as exc:
            raise StateError(f"{where} is malformed ({describe_error(exc)}); restore the state "
                             "file") from None

    def fit(self) -> TwoKernelGPR:
        """Its final surrogate, as its own campaign fits it (:func:`agent.ledger.fit_surrogate`)."""
        from agent.model.surrogate import TwoKernelGPR

        return TwoKernelGPR(self.config.search.bounds(), seed=self.config.campaign.seed,
                            cycle_time_prior=self.cycle_time, vibration_prior=self.vibration).fit(
            self.X, self.Y, self.Yvar)

    def same_motion(self, config: Config) -> bool:
        """Whether the new config's robot program moves as this campaign's did."""
        old, new = self.config.as_plain()["cell"], config.as_plain()["cell"]
        return all(old[k] == new[k] for k in MOTION_KEYS)


def _vibration_record(prior: VibrationPrior) -> dict[str, Any]:
    """A :class:`~agent.model.priors.VibrationPrior` as plain JSON data: its fields, the path
    as ``path_mm`` and ``blend_radius_mm``, the frame as its modes, the profile's filter as its
    fields, the frame's amplitude law as its record."""
    record = {f.name: getattr(prior, f.name) for f in fields(prior)
              if f.name not in ("path", "frame", "profile", "amplitude_law", "identified_frame")}
    law = prior.amplitude_law
    return {**record, "path_mm": np.asarray(prior.path.points_mm, dtype=float).tolist(),
            "blend_radius_mm": float(prior.path.blend_radius_mm), "frame": prior.frame.as_options(),
            "profile": None if prior.profile is None else asdict(prior.profile),
            "amplitude_law": None if law is None else law.as_record()}


def _vibration_from_record(data: dict[str, Any]) -> VibrationPrior:
    """The inverse of :func:`_vibration_record`; a record of before the profile's shape was
    fitted keeps its critically damped low-pass (``profile_bandwidth_hz``); one of before the
    amplitude law has a linear frame."""
    rest = {k: v for k, v in data.items()
            if k not in ("path_mm", "blend_radius_mm", "frame", "profile", "profile_bandwidth_hz",
                         "amplitude_law")}
    path = DoorPath(np.asarray(data["path_mm"], dtype=float), float(data["blend_radius_mm"]))
    if data.get("profile") is not None:
        profile: ProfileFilter | None = ProfileFilter(**data["profile"])
    elif data.get("profile_bandwidth_hz") is not None:
        profile = ProfileFilter(0.0, float(data["profile_bandwidth_hz"]), 1.0)
    else:
        profile = None
    law = None if data.get("amplitude_law") is None else AmplitudeLaw.from_record(data["amplitude_law"])
    if rest.get("mode_drive") is not None:  # JSON's lists back to the prior's tuples
        rest["mode_drive"] = tuple(tuple(float(b) for b in row) for row in rest["mode_drive"])
    return VibrationPrior(path=path, frame=ModalFrame.from_options(data["frame"]), profile=profile,
                          amplitude_law=law, **rest)


class TransferredPrior:
    """Vibration prior mean from an earlier campaign, m/s², a callable like
    :class:`~agent.model.priors.VibrationPrior` (rows ``(..., 3)`` of ``(v, a, j)`` -> ``(...)``).

    Parameters
    ----------
    predict : callable
        ``(n, 3)`` mm/s, mm/s², mm/s³ -> ``(n,)`` m/s²: the earlier posterior mean, or the
        earlier frame's φ on the new motion.
    floor_m_s2 : float
        Least value returned (the vibration GP takes its logarithm), m/s², > 0.
    source : str
        The earlier state file (for messages).
    """

    label = "transfer"  # what the ledger's ``surrogate`` column calls a model trial it chose

    def __init__(self, predict: Callable[[NDArray[np.float64]], NDArray[np.float64]], floor_m_s2: float,
                 source: str) -> None:
        self.predict, self.floor_m_s2, self.source = predict, floor_m_s2, source

    def __call__(self, X: ArrayLike) -> NDArray[np.float64]:
        rows = np.asarray(X, dtype=float)
        unique, inverse = np.unique(rows.reshape(-1, 3), axis=0, return_inverse=True)
        values = np.maximum(np.asarray(self.predict(unique), dtype=float), self.floor_m_s2)
        return values[inverse.reshape(-1)].reshape(rows.shape[:-1])


class PriorSurrogate:
    """A surrogate made of priors alone, for :func:`agent.polish.polish` before the campaign's
    own GP can be fitted: cycle time ``T_model(x) + offset_s`` with the spread
    :data:`CYCLE_TIME_SD_S` (so that the polish's ``κ·σ_T`` keeps the optimum inside Td) and
    vibration ``scale·φ(x)`` without spread.

    Attributes
    ----------
    X_train_, Y_train_ : ndarray of shape (n, 3), (n, 2)
        The points whose fitness seeds the GA (earlier and new trials) and their values.
    bounds_ : ndarray of shape (2, 3)
        The new campaign's search box.
    """

    def __init__(self, cycle_time: CycleTimePrior, offset_s: float, vibration: Callable[[ArrayLike], Any],
                 scale: float, bounds: NDArray[np.float64], X: NDArray[np.float64], Y: NDArray[np.float64]):
        self.cycle_time, self.offset_s, self.vibration, self.scale = cycle_time, offset_s, vibration, scale
        self.bounds_, self.X_train_, self.Y_train_ = bounds, X, Y

    def predict(self, X: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Means and standard deviations, ``(m, 2)`` each: s, m/s²."""
        rows = np.asarray(X, dtype=float).reshape(-1, 3)
        mean = np.stack([self.cycle_time(rows) + self.offset_s, self.scale * self.vibration(rows)], axis=1)
        std = np.zeros_like(mean)
        std[:, 0] = CYCLE_TIME_SD_S
        return mean, std


class Transfer:
    """The earlier campaigns a campaign starts from, and what they propose (module docstring).

    ``__init__`` only stores; the earlier surrogates are fitted when first needed.
    """

    def __init__(self, sources: Sequence[Source], config: Config) -> None:
        self.sources, self.config = list(sources), config
        self._fitted: dict[int, TwoKernelGPR] = {}
        self.model_from = MODEL_FROM_TRIALS

    @classmethod
    def open(cls, state: CampaignState, paths: Sequence[str | Path], config: Config,
             state_path: str | Path) -> Transfer | None:
        """The transfer of a campaign: ``paths`` (``--from``) read and recorded in a new state, or
        the sources a resumed one recorded (``paths`` empty or the same; the files themselves
        are not read again, they may be gone).

        Raises
        ------
        StateError
            A source is unreadable, or ``paths`` differ from the ones a resumed campaign started
            from, or its recorded copy of a source is malformed.
        ConfigError
            ``[campaign] surrogate`` is not ``"physics"`` (the transfer carries the vibration
            prior over, which only the physics surrogate has).
        """
        recorded = [p for p in state.provenance if p.get("kind") == "campaign"]
        given = [str(Path(p).resolve()) for p in paths]
        if recorded and given and given != [p["path"] for p in recorded]:
            started = ", ".join(p["path"] for p in recorded)
            raise StateError(f"{state_path}: this campaign started from {started}; resume it with the "
                             "same --from (or none)")
        if not (recorded or given):
            return None
        if config.campaign.surrogate != "physics":
            raise ConfigError('--from needs [campaign] surrogate = "physics" (the default)')
        if not recorded:
            if state.trials:
                raise StateError(f"{state_path}: this campaign started without --from; a transfer can "
                                 "only start a new one")
            recorded = [Source.load(p).record() for p in given]
            state.provenance.extend(recorded)
        # Rebuilt from the record even when just read: a resumed campaign sees the same sources.
        return cls([Source.from_record(r, state_path) for r in recorded], config)

    @classmethod
    def of_state(cls, state: CampaignState, state_path: str | Path) -> Transfer | None:
        """The transfer a campaign's state records (None: it did not start ``--from``)."""
        return cls.open(state, (), parse_config(state.config, str(state_path)), state_path)

    # -- the earlier models -------------------------------------------------------------------

    def fitted(self, k: int) -> TwoKernelGPR:
        """The final surrogate of source ``k`` (as its own campaign fits it)."""
        if k not in self._fitted:
            self._fitted[k] = self.sources[k].fit()
        return self._fitted[k]

    def prior(self, k: int, cell: CellEstimate) -> TransferredPrior | None:
        """Source ``k``'s vibration prior on the new cell ``cell``; None when it has none to give
        (another motion and no identified frame)."""
        gp, source = self.fitted(k), self.sources[k]
        floor = 0.05 * float(np.median(gp.Y_train_[:, 1]))  # as VibrationPrior's floor
        if source.same_motion(self.config):
            return TransferredPrior(lambda X: gp.predict(X)[0][:, 1], floor, str(source.path))
        old = gp.vibration_prior_
        if not isinstance(old, VibrationPrior):
            return None
        moved = VibrationPrior(cell.path, cell.dwell_s, old.frame, old.floor_m_s2, cell.n_cycles,
                               cell.lowpass_hz, old.profile, old.z_gain, old.amplitude_law,
                               old.law_mode, mode_drive=old.mode_drive)
        return TransferredPrior(moved, floor, str(source.path))

    # -- proposals ----------------------------------------------------------------------------

    def first_proposal(self, X: NDArray[np.float64], Y: NDArray[np.float64],
                       recordings: list[list[Recording]]) -> dict[str, float]:
        """The next trial while the campaign has fewer than :attr:`model_from` completed ones.

        ``X`` (n, 3), ``Y`` (n, 2) and ``recordings`` are the new campaign's completed trials
        (n = 0 or 1): the GA optimum of a :class:`PriorSurrogate` for the new Td.
        """
        from agent.polish import polish

        config = self.config
        cell = CellEstimate.from_config(config.cell)
        time_law = CycleTimePrior.from_estimate(cell)
        vibration: Callable[[ArrayLike], Any] | None = self.prior(0, cell)
        offset_s, scale = 0.0, 1.0
        if len(X):
            offset_s = float(np.mean(Y[:, 0] - time_law(X)))
            # Too little motion in the recordings (ValueError): the transferred prior alone.
            with contextlib.suppress(ValueError):
                identified = self._with_earlier_drive(VibrationPrior.identify(cell, recordings, X, Y[:, 1]))
                vibration = self._with_earlier_residual(identified)
        if vibration is None:
            raise ConfigError(f"--from {self.sources[0].path}: another robot program and no identified "
                              "frame: nothing to transfer")
        if len(X):
            scale = float(np.mean(Y[:, 1] / vibration(X)))
        old = self.fitted(0)
        seeds = np.vstack([old.X_train_, X]) if len(X) else old.X_train_
        seed_y = np.vstack([old.Y_train_, Y]) if len(X) else old.Y_train_
        model = PriorSurrogate(time_law, offset_s, vibration, scale, _box(config), seeds, seed_y)
        vibrations = list(seed_y[:, 1])
        polished = polish(model, config.objective.cycle_time_max_s, vibrations,  # type: ignore[arg-type]
                          kappa=config.campaign.polish_kappa, seed=config.campaign.seed + len(X),
                          cross_check=False)
        return polished.params

    def _with_earlier_drive(self, phi: VibrationPrior) -> VibrationPrior:
        """The new frame's ``φ`` with the earlier campaign's vertical drive ``κ``.

        Without ``κ``, ``φ`` misplaces the optimum even with the true frame: on the sister cell of
        modes +10 % and damping ×0.7 the optimum of ``φ`` with the simulator's frame and
        ``κ = 0`` is 6.5 % above the true one, with its ``κ`` 4.4 %. ``κ`` is how the lift pushes
        the frame through the mount, the robot's and the mount's more than the frame's modes,
        so at the second trial the earlier cell's estimate, from all its trials, stands in for
        the one of the new campaign's first; its own surrogate fits its own from the third trial
        on. A per-mode drive that the new trial's own waveforms ask for (docs/method.md §9.11)
        replaces ``κ`` in ``φ`` and stays.
        """
        earlier = self.fitted(0).vibration_prior_
        if not isinstance(earlier, VibrationPrior):
            return phi
        return replace(phi, z_gain=earlier.z_gain)

    def _with_earlier_residual(self, phi: VibrationPrior) -> Callable[[ArrayLike], Any]:
        """The new frame's ``φ`` times the earlier campaign's learned ratio ``A/φ_old`` (its
        vibration GP's mean on the log scale), when it ran the same motion: what the frame
        model misses (lift, blends, sensor) carries over to a sister cell, the frame does not."""
        old = self.fitted(0)
        earlier = old.vibration_prior_
        if not (self.sources[0].same_motion(self.config) and isinstance(earlier, VibrationPrior)):
            return phi

        def vibration(X: ArrayLike) -> NDArray[np.float64]:
            rows = np.asarray(X, dtype=float).reshape(-1, 3)
            return phi(rows) * old.predict(rows)[0][:, 1] / earlier(rows)

        return vibration

    def better_of(self, own: TwoKernelGPR, X: NDArray[np.float64], Y: NDArray[np.float64],
                  Yvar: NDArray[np.float64], priors: Priors) -> TwoKernelGPR:
        """``own`` (the campaign's surrogate) or the same GP with an earlier campaign's vibration
        prior, whichever predicts the trials better (leave-one-out log predictive density of
        the vibration model each uses); ``own`` below the trials a choice needs."""
        from agent.model.surrogate import MIN_TRIALS_FOR_CHOICE, TwoKernelGPR

        if len(X) < MIN_TRIALS_FOR_CHOICE:
            return own
        cell = priors.cell or CellEstimate.from_config(self.config.cell)
        best, best_lpd = own, _vibration_lpd(own)
        for k in range(len(self.sources)):
            prior = self.prior(k, cell)
            if prior is None:
                continue
            candidate = TwoKernelGPR(self.config.search.bounds(), seed=self.config.campaign.seed,
                                     cycle_time_prior=priors.cycle_time, vibration_prior=prior)
            candidate.fit(X, Y, Yvar)
            lpd = _vibration_lpd(candidate)
            if candidate.vibration_prior_ is not None and lpd > best_lpd:
                best, best_lpd = candidate, lpd
        return best


def _vibration_lpd(gp: TwoKernelGPR) -> float:
    """The leave-one-out log predictive density (nats) of the vibration model ``gp`` uses;
    ``-inf`` when it made no choice (no vibration prior)."""
    choice = gp.prior_choice_.get("vibration")
    if choice is None:
        return -np.inf
    return float(choice["lpd_prior"] if choice["prior"] else choice["lpd_plain"])


def _box(config: Config) -> NDArray[np.float64]:
    from agent.model.surrogate import search_bounds

    return search_bounds(config.search.bounds())
