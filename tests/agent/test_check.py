"""``quietframe check``: an unchanged simulated cell passes, one whose main mode moved is flagged."""

from __future__ import annotations

import json
import subprocess

import pytest
from cli_process import run_cli
from conftest import simulated_frame

from agent.check import CheckResult, Comparison
from agent.cli import main
from agent.state import load_state

# Ours: the module's campaign and its checks run long on a busy machine.
pytestmark = pytest.mark.timeout(400)
MOVED_MODE = simulated_frame((8.36, 0.02, 0.01), (21.0, 0.03, 0.004))


def test_comparison_outside_is_signed_distance_beyond_the_interval():
    inside = Comparison(3, "recommendation", "vibration", 1.0, 1.0, 0.9, 1.1)
    above = Comparison(3, "recommendation", "vibration", 1.5, 1.0, 0.9, 1.1)
    below = Comparison(4, "informative point", "cycle_time", 0.72, 0.75, 0.74, 0.76)
    assert inside.inside and inside.outside == 0.0
    assert above.outside == pytest.approx(0.4) and not above.inside
    assert below.outside == pytest.approx(-0.02)
    line = CheckResult("t", (inside, above, below), ()).line()
    assert "no longer" in line and "vibration at the recommendation (trial 3)" in line and "+40 %" in line
    assert "and 1 more outside" in line
    assert CheckResult("t", (inside,), ()).passed is True
    assert CheckResult("t", (), ("trial 5: broken",)).passed is None


def test_the_informative_point_is_a_trial_where_a_moved_mode_shows_most():
    """Near a recommendation where a 10 % mode move changes φ by 3 %, no point shows it; the
    campaign's own trials (measured: the model is surest there) include one where it changes
    φ by over 20 %."""
    import numpy as np

    from agent.check import PROBE_SHIFT, _moved, informative_points
    from agent.model.priors import CycleTimePrior, VibrationPrior
    from agent.model.surrogate import TwoKernelGPR
    from objectives.frame import FrameMode, ModalFrame
    from objectives.path import DoorPath

    box = {"v": (1000.0, 3000.0), "a": (20000.0, 80000.0), "j": (500000.0, 2500000.0)}
    frame = ModalFrame((FrameMode(7.6, 0.02, 0.01), FrameMode(21.0, 0.03, 0.004)))
    phi = VibrationPrior(DoorPath(), 0.05, frame, floor_m_s2=0.05)
    law = CycleTimePrior(stroke_mm=DoorPath().length_mm, dwell_s=0.05)
    lo, hi = np.array(list(box.values())).T
    X = lo + (hi - lo) * np.random.default_rng(1).random((8, 3))

    def change(rows):
        return np.min([np.abs(np.log(_moved(phi, 1 + s * PROBE_SHIFT)(rows) / phi(rows))) for s in (-1, 1)],
                      axis=0)

    Y = np.column_stack([law(X), phi(X)])
    gp = TwoKernelGPR(box, cycle_time_prior=law, vibration_prior=phi).fit(X, Y, (0.01 * Y) ** 2)
    centre = X[np.argmin(change(X))]
    assert change(centre[None])[0] < 0.03
    (x,) = informative_points(gp, centre, 1)
    assert any(np.array_equal(x, row) for row in X) and change(x[None])[0] > 0.2


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    from conftest import campaign_toml

    folder = tmp_path_factory.mktemp("check")
    cfg = folder / "c.toml"
    cfg.write_text(campaign_toml(budget=8, initial=3, repeats=4))
    moved = folder / "moved.toml"
    moved.write_text(campaign_toml(budget=8, initial=3, repeats=4, adapter=MOVED_MODE))
    state = folder / "S.json"
    assert main(["run", str(cfg), "--state", str(state), "--json"]) == 0
    return cfg, moved, state


def _check(*args: str) -> subprocess.CompletedProcess:
    return run_cli(["check", *args], timeout=350)


def test_unchanged_cell_passes_and_a_moved_mode_is_flagged(finished):
    _, moved, state = finished
    before = load_state(state)
    same = _check(str(state), "--json")
    assert same.returncode == 0, same.stderr
    record = json.loads(same.stdout)
    assert record["passed"] is True, record["line"]
    assert {c["role"] for c in record["comparisons"]} == {"recommendation", "informative point"}

    flagged = _check(str(state), "--config", str(moved))
    assert flagged.returncode == 0, flagged.stderr
    line = flagged.stdout.strip()
    assert "\n" not in line and line.startswith("check: the cell no longer behaves as the model predicts: ")
    assert "vibration" in line

    after = load_state(state)
    checks = [t for t in after.trials if t.kind == "check"]
    assert len(checks) == 4 and all(t.status == "completed" and t.ax_index is None for t in checks)
    assert [t.index for t in after.counted()] == [t.index for t in before.counted()]  # not model data
    assert [c["passed"] for c in after.checks] == [True, False]
    assert after.recommendation == before.recommendation
    assert main(["run", str(finished[0]), "--state", str(state), "--json"]) == 0  # nothing left to do
    assert len(load_state(state).trials) == len(after.trials)


def test_status_and_report_show_the_last_check(finished, tmp_path, capsys):
    _, _, state = finished
    if not load_state(state).checks:
        pytest.skip("needs the check of the test above")
    assert main(["status", str(state)]) == 0
    out = capsys.readouterr().out
    assert "check:" in out and "check trials 4" in out
    assert main(["status", str(state), "--json"]) == 0
    counts = json.loads(capsys.readouterr().out)["counts"]
    saved = load_state(state)
    assert counts["check"] == 4 and sum(t.kind == "check" for t in saved.trials) == 4
    assert counts["completed"] == len(saved.counted()) == len(saved.trials) - 4  # the campaign's own
    assert main(["report", str(state), "--out", str(tmp_path / "r")]) == 0
    html = (tmp_path / "r" / "index.html").read_text(encoding="utf-8")
    assert "Checks" in html and "behaves as the model predicts" in html


def test_check_without_recommendation_is_one_line(tmp_path, write_config):
    from agent.config import load_config
    from agent.state import new_state, save_state

    state = tmp_path / "S.json"
    save_state(state, new_state(load_config(write_config(budget=8)).as_plain()))
    refused = _check(str(state))
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1
    assert refused.stderr.startswith("quietframe: error: ") and "no recommendation yet" in refused.stderr
