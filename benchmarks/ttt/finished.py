"""Finished campaigns as benchmark fixtures: run once per (problem, Td, seed, budget), kept.

The check and transfer benchmarks (issue 19) start from a campaign that has ended on a
problem's cell. Each is an ordinary campaign (:class:`agent.campaign.Campaign`, default
config of :meth:`~benchmarks.ttt.problems.Problem.config`) whose state file and recordings
stay under a work folder (default ``runs/bench-campaigns/``, not in git: ~350 kB of
recordings per 10 trials), so a rerun reuses it instead of spending its trials again.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from benchmarks.ttt.problems import ROOT, Problem

WORK = ROOT / "runs" / "bench-campaigns"
REPEATS = 4


def campaign_config(problem: Problem, td_s: float, seed: int, budget: int,
                    overrides: dict[str, dict[str, Any]] | None = None) -> Any:
    """The validated campaign config of ``problem`` (``agent.config.Config``)."""
    from agent.config import parse_config

    plain = problem.config(td_s, seed=seed, budget=budget, repeats=REPEATS, overrides=overrides)
    return parse_config(plain, f"{problem.name}/s{seed}")


def finished_campaign(problem: Problem, td_s: float, seed: int, budget: int, work: Path = WORK) -> Path:
    """The state file of a campaign on ``problem`` that has spent ``budget`` trials.

    Run now unless a state file of that (problem, Td, seed, budget) with a recommendation
    already exists under ``work``; an unfinished one is resumed.
    """
    from agent.campaign import Campaign
    from agent.state import StateLock, load_state

    path = work / problem.name / f"td{td_s:g}-b{budget}-s{seed}" / "S.json"
    if path.exists() and load_state(path).recommendation is not None:
        return path
    with StateLock(path):  # two workers needing the same source: the second is refused, not mixed in
        Campaign(campaign_config(problem, td_s, seed, budget), path).run()
    return path


def copy_campaign(state_path: Path, target_dir: Path) -> Path:
    """A copy of a campaign (state file and recordings) in ``target_dir``; the new state path."""
    target_dir.mkdir(parents=True, exist_ok=True)
    target = target_dir / state_path.name
    shutil.copy2(state_path, target)
    recordings = state_path.with_name(f"{state_path.stem}.recordings")
    shutil.copytree(recordings, target_dir / recordings.name, dirs_exist_ok=True)
    return target
