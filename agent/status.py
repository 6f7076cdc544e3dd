"""``quietframe status``: the ledger, the incumbent and what the model believes."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from agent.ledger import fit_surrogate, incumbent, is_feasible, load_campaign_config
from agent.state import CampaignState, load_state

# Ours: fewer completed trials than this and a leave-one-out score says nothing.
MIN_TRIALS_FOR_MODEL = 4


def campaign_status(state_path: str | Path) -> dict[str, Any]:
    """Everything ``quietframe status`` shows, as plain data.

    Returns
    -------
    dict
        ``trials`` (the ledger rows), ``counts`` of the campaign's own trials by status plus
        ``rerun`` (trials that needed more than one run), and ``check``: the re-measurements of
        ``quietframe check`` (any status; no model data, no budget, so in no other count),
        ``incumbent`` (ledger row + ``feasible``) and ``model``:
        leave-one-out ``rmse`` and ``relative`` (RMSE over the data's standard deviation)
        per output, when there are at least :data:`MIN_TRIALS_FOR_MODEL` completed trials, and
        ``cell``: the cell the trials measured against ``[cell]`` (physics surrogate; None
        before it is identified), ``checks``: the verdicts of ``quietframe check``,
        ``provenance``: the earlier campaigns it started from (``run --from``; path, sha256,
        trials, Td, recommendation, without the copy of their data the state keeps).
    """
    state = load_state(state_path)
    config = load_campaign_config(state, str(state_path))
    td = config.objective.cycle_time_max_s
    searched = [t for t in state.trials if t.kind != "check"]
    counts = {s: sum(t.status == s for t in searched)
              for s in ("completed", "failed", "abandoned", "running")}
    counts["rerun"] = sum(len(t.attempts) > 1 for t in searched)
    counts["check"] = len(state.trials) - len(searched)
    best = incumbent(state, td)
    report: dict[str, Any] = {
        "state": str(state_path),
        "td_s": td,
        "budget": state.budget or config.campaign.budget,  # what the last run spent up to
        "trials": [t.model_dump(mode="json") for t in state.trials],
        "counts": counts,
        "incumbent": None if best is None else {**best.model_dump(mode="json"),
                                                "feasible": is_feasible(best, td)},
        "recommendation": state.recommendation,
        "cell": state.cell,
        "checks": state.checks,
        "provenance": [{k: v for k, v in p.items() if k != "data"} for p in state.provenance],
    }
    if counts["completed"] < MIN_TRIALS_FOR_MODEL:
        report["model_note"] = (f"{counts['completed']} completed trial(s); the model is scored "
                                f"from {MIN_TRIALS_FOR_MODEL}")
        return report
    report["model"] = {"loo": {name: {"rmse": s["rmse"], "relative": s["rmse_over_std"]}
                               for name, s in loo_summary(state, state_path).items()
                               if math.isfinite(s["rmse"])}}
    return report


def loo_summary(state: CampaignState, state_path: str | Path) -> dict[str, dict[str, float]]:
    """:meth:`agent.model.surrogate.TwoKernelGPR.loo_summary` of the surrogate of the completed trials.

    The campaign stores the summary of every surrogate it fits (``state.model_fit``, with the
    number of completed trials it saw); while that number still holds, the stored summary is
    the one a refit would give (same data, same seed), so ``status`` shows it without importing
    torch or identifying the frame again. Otherwise the surrogate is fitted here.
    """
    cached = state.model_fit
    if cached is not None and cached.get("completed") == len(state.counted()):
        return cached["loo"]
    return fit_surrogate(state, str(state_path)).loo_summary()
