"""Where a campaign's computer time goes, at 10, 30 and 100 trials (issue 16).

Run: ``.venv/bin/python -m benchmarks.bench_speed``. For each size it runs the simulated cell
of the default config directly (no optimiser: trials at scrambled Sobol points, 4 repeats, as
cheap as the simulator is), writes the campaign state and its recordings to a temporary
folder, and times, on the default physics surrogate:

* **cell** — identifying the cell (stroke, dwell, Y span) from the trials (``identify_cell``;
  its Y-span fit is remembered between proposals once its inputs stop changing);
* **frame** / **frame, between** — identifying the modal frame from every recording and the
  executed profile's low-pass (``VibrationPrior.identify``): multi-started, and started from the
  multi-start's frame of all trials but the last (as between two full fits, docs/method.md
  §9.2: a campaign fits fully every fit below 8 trials and one in 4 after);
* **GP fit** / **GP fit, between** — fitting both GPs with their physics priors and the plain
  GPs they are compared with (``TwoKernelGPR.fit``), and with the choice of the full fit to all
  trials but the last (``keep_priors``: the chosen GPs only); both started from the fit to all
  trials but the last, as a campaign's fits are (``warm_start``, from 8 trials on);
* **φ** — the vibration prior on one proposal's candidate set (Sobol + local points), in one
  thread (the search's candidate scoring splits it over two: ``phi_threads``);
* **search** — the physics-default search on the fitted GP (``agent.model.acquisition.propose``);
* **proposal** / **proposal, between** — all of one physics-default proposal as the campaign
  makes it: cell, frame, GP fit and search (``fit_surrogate`` on the recordings held in memory,
  then ``propose``), at a full fit / between two (the GPs started from the fit before, as in
  the GP fit columns); **proposal, exploring** — one of the exploring proposals that every
  third model trial from the sixth is (``[campaign] explore_every``): the same fit between two
  full fits, then the surrogate without the vibration prior (``exploring_surrogate``) and its
  gradient search; all against **plain** —
  one plain-surrogate proposal (GP fit and gradient search, :mod:`benchmarks.bench_proposal`);
* **GA** — polish of four targets (Td = 0.7, 0.75, 0.8, 0.9 s, with the L-BFGS-B cross-check)
  and the 10-point trade-off curve, all side by side (``polish_with_curve``, as
  ``quietframe polish --target …``: half of the runs in a forked process), on the fitted
  surrogate; its CPU seconds include the forked process's;
* **status** / **status, refit** / **polish CLI** — ``quietframe status`` (on a state holding
  the stored model fit and the measured cell's record, as a campaign leaves it; and on one
  without them, where it fits the
  surrogate itself) and ``quietframe polish --target …`` (at 10 trials) as a user
  runs them (a fresh process: imports, state load, fits included);
* **save** — the atomic JSON write of the state at 10, 100 and 300 trials (what the
  campaign does after every state change: the ledger only, no Ax snapshot), the file's size,
  and the rebuild of the Ax experiment from the ledger that a resuming process does once.

Prints the tables and writes ``benchmarks/results/speed.md``; ``--saves`` measures the saves
only and replaces just their table there. Wall seconds, median of ``REPEATS`` runs (one for the
GA and the polish command); the machine and its load are recorded with the numbers.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from scipy.stats import qmc

from adapters import MotionParams, load_adapter
from agent.config import Config
from agent.measure import trial_features
from agent.state import (
    Attempt,
    CampaignState,
    Trial,
    load_state,
    new_state,
    now_iso,
    save_recordings,
    save_state,
)

if TYPE_CHECKING:
    from agent.model.surrogate import TwoKernelGPR

SIZES = (10, 30, 100)
SAVE_SIZES = (10, 100, 300)
REPEATS = 3
HEAVY_REPEATS = 1  # the GA and the polish command: tens of seconds each on a busy machine
POLISH_CLI_SIZES = (10,)  # the polish command end to end (the issue measured it at 8 trials)
TARGETS_S = (0.7, 0.75, 0.8, 0.9)  # the polish targets of the measurement
RESULTS = Path(__file__).parent / "results" / "speed.md"
# One proposal's candidate set: agent.model.acquisition's Sobol points plus its local perturbations.
N_CANDIDATES = 512 + 4 * 64


def _sobol(n: int, seed: int) -> np.ndarray:
    """``n`` scrambled Sobol points of the unit cube (any ``n``: balance is not needed here)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*balance properties of Sobol", category=UserWarning)
        return qmc.Sobol(3, scramble=True, seed=seed).random(n)


def simulated_state(config: Config, n: int, state_path: Path, seed: int = 0) -> CampaignState:
    """A completed-looking campaign of ``n`` simulated trials at Sobol points, saved to
    ``state_path`` with its recordings beside it (each row with one attempt and its duration,
    as a campaign's are)."""
    adapter = load_adapter(config.as_plain())
    box = np.array([config.search.v, config.search.a, config.search.j]).T
    unit = _sobol(n, seed)
    state = new_state({**config.as_plain(), "campaign": {**config.as_plain()["campaign"], "budget": n}})
    for index, x in enumerate(box[0] + unit * (box[1] - box[0])):
        params = dict(zip(("v", "a", "j"), map(float, x), strict=True))
        recordings = adapter.run_trial(MotionParams(**params), repeats=config.campaign.repeats)
        features = trial_features(recordings)
        stamp = now_iso()
        state.trials.append(Trial(
            index=index, ax_index=index, kind="initial", params=params, status="completed",
            attempts=[Attempt(started_at=stamp, finished_at=stamp)], duration_s=1.0,
            per_repeat=features.per_repeat, mean=features.mean, sem=features.sem,
            recordings=save_recordings(state_path, f"trial-{index:04d}", recordings)))
    save_state(state_path, state)
    return state


def after_the_fit_before(state: CampaignState, state_path: Path) -> tuple[CampaignState, CampaignState]:
    """``state`` with the records a campaign holds after its fit to all its trials but the last,
    for a full fit next and for a fit between two full fits: both with the GPs' hyperparameters
    that the next fit starts from (:func:`agent.ledger.warm_start`), the second also with that
    fit's multi-start frame and its model choice, which the fits between two full fits reuse
    (:func:`agent.model.priors.between_full_fits`)."""
    from agent.ledger import choice_record, fit_surrogate, hyperparameter_record, physics_priors

    last = max(t.index for t in state.counted())
    earlier = state.model_copy(update={"trials": [t for t in state.trials if t.index != last]})
    m = len(earlier.counted())
    priors = physics_priors(earlier, str(state_path))
    gp = fit_surrogate(earlier, str(state_path), priors=priors)
    model_fit = {**(state.model_fit or {}), "hyperparameters": hyperparameter_record(gp, m, None)}
    cell = {**(state.cell or {}), "frame_multistart": priors.frame_multistart}
    between = {"cell": cell, "model_fit": {**model_fit, "choice": choice_record(gp, m)}}
    return state.model_copy(update={"model_fit": model_fit}), state.model_copy(update=between)


def fitted_as_a_campaign(state_path: Path) -> TwoKernelGPR:
    """The surrogate of the campaign state at ``state_path`` fitted as the campaign fits it, and
    the state saved with what the campaign keeps of that fit (the measured cell's record, the
    model's leave-one-out summary), which ``status`` shows without refitting."""
    from agent.campaign import Campaign
    from agent.ledger import load_campaign_config

    campaign = Campaign(load_campaign_config(load_state(state_path), str(state_path)), state_path,
                        warn=lambda _: None)
    gp = campaign.surrogate()
    campaign.save()
    return gp


class Timing(NamedTuple):
    """Median seconds of a stage: on the wall clock, and of CPU (this process's threads, or the
    command's process) — on a machine shared with other jobs the CPU seconds are close to what
    the wall would show on an idle one."""

    wall_s: float
    cpu_s: float


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _own_and_children_cpu_s() -> float:
    return time.process_time() + _children_cpu_s()


def _median_s(run: Callable[[], Any], repeats: int = REPEATS, cpu: Callable[[], float] = time.process_time,
              ) -> Timing:
    """Median wall and CPU seconds of ``repeats`` calls of ``run``."""
    walls, cpus = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), cpu()
        run()
        walls.append(time.perf_counter() - start)
        cpus.append(cpu() - start_cpu)
    return Timing(statistics.median(walls), statistics.median(cpus))


def _cli_s(*args: str, repeats: int = REPEATS) -> Timing:
    """Seconds of one ``quietframe`` command in a fresh interpreter (median)."""
    command = [sys.executable, "-c", "import sys; from agent.cli import main; sys.exit(main())", *args]
    return _median_s(lambda: subprocess.run(command, check=True, capture_output=True), repeats,
                     cpu=_children_cpu_s)


def _plain_proposal_s(n: int) -> Timing:
    """One plain-surrogate proposal at ``n`` trials, its GP fit included
    (:func:`benchmarks.bench_proposal.plain_proposal`)."""
    from benchmarks.bench_proposal import plain_proposal

    plain_proposal("fused", n)  # warm-up: the first gradient search in the process
    return _median_s(lambda: plain_proposal("fused", n))


def time_stages(config: Config, n: int, folder: Path) -> dict[str, Timing]:
    """Seconds per stage at ``n`` trials (see the module docstring)."""
    from agent.ledger import (
        exploring_surrogate,
        fit_surrogate,
        reused_choice,
        training_data,
        trial_recordings,
        warm_start,
    )
    from agent.model import acquisition as physics_search
    from agent.model.priors import (
        CellEstimate,
        VibrationPrior,
        cycle_time_prior_for,
        frame_start,
        identify_cell,
    )
    from agent.model.surrogate import TwoKernelGPR
    from agent.polish import polish_with_curve

    path = folder / f"S{n}.json"
    state = simulated_state(config, n, path)
    status_refit = _cli_s("status", str(path))  # no stored fit yet: status fits the surrogate itself
    held: dict = {}  # trial index -> its recordings, as the campaign keeps them in memory
    recordings = trial_recordings(state, path, held)
    cell = CellEstimate.from_config(config.cell)
    X, Y, Yvar = training_data(state)
    td, seed, kappa = config.objective.cycle_time_max_s, config.campaign.seed, config.campaign.polish_kappa
    gp = fitted_as_a_campaign(path)
    vib = list(Y[:, 1])
    lo, span = gp.bounds_[0], gp.bounds_[1] - gp.bounds_[0]
    unit = _sobol(N_CANDIDATES, 0)

    fitted_state = load_state(path)  # with the records of its full fit (fitted_as_a_campaign)
    full, between = after_the_fit_before(fitted_state, path)
    start = frame_start(between.cell["frame_multistart"], n)
    choice = reused_choice(between.model_fit["choice"], n)

    warm = warm_start(full.model_fit["hyperparameters"], n)  # the fit to n - 1 trials

    def gp_fit(keep_priors: dict[str, bool] | None = None) -> None:
        TwoKernelGPR(config.search.bounds(), seed=seed, cycle_time_prior=cycle_time_prior_for(config),
                     vibration_prior=gp.vibration_prior, keep_priors=keep_priors,
                     warm_start=warm).fit(X, Y, Yvar)

    def ga() -> None:  # as `quietframe polish --target ...` does it
        polish_with_curve(gp, TARGETS_S, vib, curve_points=10, kappa=kappa, seed=seed, cross_check=True)

    def proposal(of: CampaignState) -> None:
        physics_search.propose(fit_surrogate(of, str(path), held), td, seed=seed)

    def exploring(of: CampaignState) -> None:  # as Campaign.surrogate_without_vibration_prior
        gp = fit_surrogate(of, str(path), held)
        physics_search.propose(exploring_surrogate(of, gp, str(path)), td, seed=seed)

    return {
        "cell": _median_s(lambda: identify_cell(config.cell, X, Y[:, 0], np.sqrt(Yvar[:, 0]), recordings)),
        "frame": _median_s(lambda: VibrationPrior.identify(cell, recordings, X, Y[:, 1])),
        "frame, between": _median_s(lambda: VibrationPrior.identify(cell, recordings, X, Y[:, 1],
                                                                    start_frame=start)),
        "GP fit": _median_s(gp_fit),
        "GP fit, between": _median_s(lambda: gp_fit(choice)),
        "φ": _median_s(lambda: gp.vibration_prior(lo + unit * span)),
        "search": _median_s(lambda: physics_search.propose(gp, td, seed=seed)),
        "proposal": _median_s(lambda: proposal(full)),
        "proposal, between": _median_s(lambda: proposal(between)),
        "proposal, exploring": _median_s(lambda: exploring(between)),
        "plain": _plain_proposal_s(n),
        "GA": _median_s(ga, HEAVY_REPEATS, cpu=_own_and_children_cpu_s),  # its forked half too
        "status": _cli_s("status", str(path)),
        "status, refit": status_refit,
        **({"polish CLI": _cli_s("polish", str(path), "--target", *map(str, TARGETS_S),
                                 repeats=HEAVY_REPEATS)} if n in POLISH_CLI_SIZES else {}),
    }


def time_saves(config: Config, folder: Path) -> dict[int, dict[str, float]]:
    """Per ledger size: the state file's kB, the wall and CPU seconds of a campaign's save (one
    row changed since the last one, as after a trial; the atomic write included) and of
    rebuilding the Ax experiment from its ledger."""
    from agent.ax_engine import Optimizer

    state = simulated_state(config, max(SAVE_SIZES), folder / "big.json")
    out = {}
    for n in SAVE_SIZES:
        part = state.model_copy(update={"trials": state.trials[:n]})
        path = folder / f"save{n}.json"

        def save(p: CampaignState = part, path: Path = path) -> None:
            p.trials[-1].duration_s = p.trials[-1].duration_s  # the row a campaign just changed
            save_state(path, p)

        save()  # every row's text as after the campaign's own earlier saves
        save_s = _median_s(save)
        rebuild_s = _median_s(lambda p=part: Optimizer.rebuild(config, p.trials)).wall_s
        out[n] = {"kB": path.stat().st_size / 1e3, "write": save_s.wall_s, "cpu": save_s.cpu_s,
                  "rebuild": rebuild_s}
    return out


SAVES_HEADER = ("| trials in the state | state kB | save s (wall) | save ms (CPU) "
                "| Ax rebuild s (once, on resume) |")


def _save_lines(saves: dict[int, dict[str, float]], load: float) -> list[str]:
    per_trial_kb = (saves[max(SAVE_SIZES)]["kB"] - saves[min(SAVE_SIZES)]["kB"]) / (
        max(SAVE_SIZES) - min(SAVE_SIZES))
    return [
        SAVES_HEADER,
        "| ---: | ---: | ---: | ---: | ---: |",
        *[f"| {n} | {s['kB']:.0f} | {s['write']:.3f} | {1e3 * s['cpu']:.1f} | {s['rebuild']:.2f} |"
          for n, s in saves.items()],
        "",
        "The state holds the config and the ledger only (schema 2). A save serialises only what "
        "changed since the last one: each finished ledger row keeps its JSON text "
        "(`agent/state.py:Trial.json_text`, renewed when a field is assigned), so its CPU barely "
        "grows with the trials (what does is joining and writing the text); the bytes written grow "
        f"by ≈ {per_trial_kb:.1f} kB per trial, in one atomic write (temporary file, fsync, rename) "
        "whose wall time is mostly the fsync. Dumping the whole ledger at every save, as before, "
        "took 0.5 / 4.5 / 21 ms of CPU at 10 / 100 / 300 trials (0.052 s wall at 300, load 10), "
        "and schema 1 (a569c3f) "
        "added Ax's snapshot to every write: 0.127 / 1.131 / 3.379 s of snapshot at 10 / 100 / 300 "
        "trials, three writes per trial. The Ax work moved to the resume, "
        "once per process: the rebuild attaches every trial and then all completed trials' data in "
        "one `Experiment.attach_data` call (`agent/ax_engine.py:complete_many`), so it is linear in "
        "the trials (completing them one by one through `Client.complete_trial`, which re-combines "
        "Ax's whole data table at every call, took 0.21 / 2.16 / 7.66 s, growing with their square). "
        f"Median of {REPEATS}; load average {load:.1f} when the saves were measured.",
    ]


def _replace_saves(text: str, lines: list[str]) -> str:
    """``speed.md`` with its save table (from its header to the end) replaced by ``lines``."""
    return text.split("| trials in the state")[0] + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    from agent.allocator import keep_freed_memory
    from agent.logs import quiet_libraries

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--saves", action="store_true", help="measure the saves only")
    args = parser.parse_args(argv)
    quiet_libraries(load_ax=True)
    keep_freed_memory()  # as the quietframe command does (agent.allocator)
    config = Config()
    if args.saves:
        with tempfile.TemporaryDirectory() as tmp:
            saves = time_saves(config, Path(tmp))
        lines = _save_lines(saves, os.getloadavg()[0])
        RESULTS.write_text(_replace_saves(RESULTS.read_text(), lines))
        print("\n".join(lines))
        return
    load_at_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        stages = {}
        for n in SIZES:
            stages[n] = time_stages(config, n, Path(tmp))
            times = ", ".join(f"{k} {v.wall_s:.2f} ({v.cpu_s:.2f} CPU) s" for k, v in stages[n].items())
            print(f"{n:>4} trials: {times}", flush=True)
        saves = time_saves(config, Path(tmp))
    names = list(stages[SIZES[0]])
    load = os.getloadavg()[0]
    lines = [
        "# Where the time goes",
        "",
        f"`python -m benchmarks.bench_speed`; Python {platform.python_version()}, {os.cpu_count()} cores, "
        f"load average {load_at_start:.1f} when it started and {load:.1f} when it finished (other "
        "jobs shared the machine; an idle one reads 0). Seconds, wall / CPU (the CPU seconds are "
        f"close to an idle machine's wall), median of {REPEATS} (GA, polish CLI: {HEAVY_REPEATS}); "
        "default config (physics surrogate, fused acquisition), trials simulated at Sobol points, "
        "4 repeats each.",
        "",
        "| trials | " + " | ".join(names) + " |",
        "| ---: |" + " ---: |" * len(names),
        *[f"| {n} | " + " | ".join(f"{stages[n][k].wall_s:.2f} / {stages[n][k].cpu_s:.2f}" if k in stages[n]
                                   else "–" for k in names) + " |"
          for n in SIZES],
        "",
        "cell: identify stroke, dwell and Y span from the trials; frame: identify the modal frame "
        "from all recordings, multi-started; frame, between: the same started from the multi-start's "
        "frame of all trials but the last (as a campaign does between two full fits, "
        "docs/method.md §9.2); GP fit: both GPs with their priors and the plain GPs they are "
        "compared with; GP fit, between: with the choice of the full fit to all trials but the "
        f"last (the chosen GPs only); φ: the vibration prior on one proposal's {N_CANDIDATES} candidates, "
        "in one thread (the search scores them in two, agent.model.priors.phi_threads); "
        "search: the physics-default search on the fitted GP; proposal: all of one physics-default "
        "proposal (cell + frame + GP fit + search, recordings in memory as in a campaign); "
        "proposal, between: the same between two full fits (frame and GP fit as in their "
        "between columns); proposal, exploring: an exploring proposal between two full fits "
        "(`explore_every`: the campaign's surrogate as in proposal, between, then the surrogate "
        "without the vibration prior and its gradient search); "
        "plain: one plain-surrogate proposal, GP fit and gradient search (bench_proposal's): "
        "the column to compare with proposal; GA: polish of "
        f"Td = {', '.join(map(str, TARGETS_S))} s (with L-BFGS-B cross-check) and the 10-point trade-off "
        "curve side by side, half of the runs in a forked process (its CPU counted); "
        "status: the command in a fresh process, on a state holding the campaign's stored "
        "leave-one-out summary; status, refit: the same on a state without it (or with one from "
        "fewer trials), where status fits the surrogate itself; "
        "polish CLI: `quietframe polish S.json --target 0.7 0.75 0.8 0.9` in a fresh process.",
        "",
        *_save_lines(saves, load),
    ]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
