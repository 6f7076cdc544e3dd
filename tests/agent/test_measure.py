"""Trial features from recordings: a recording cut short is refused, not mismeasured."""

import pytest

from adapters import MotionParams, Recording
from adapters.simulated import SimulatedCell
from agent.measure import BadSignal, trial_features

CASE_B = MotionParams(2000.0, 50000.0, 2.5e6)


def _cut(rec: Recording, fraction: float) -> Recording:
    n = int(len(rec.robot_acc) * fraction)
    return Recording(rec.fs, rec.robot_acc[:n], rec.frame_acc[:n], rec.n_cycles, rec.meta)


@pytest.mark.parametrize("fraction", [0.2, 0.25, 0.4, 0.45])
def test_a_recording_cut_during_the_motion_is_refused(fraction):
    (rec,) = SimulatedCell(seed=0).run_trial(CASE_B, repeats=1)
    with pytest.raises(BadSignal, match=r"repeat 1: (4 cycles of .* do not fit|no motion found)"):
        trial_features([_cut(rec, fraction)])


def test_a_recording_cut_after_the_motion_still_measures_the_same():
    (rec,) = SimulatedCell(seed=0).run_trial(CASE_B, repeats=1)
    whole = trial_features([rec]).mean["cycle_time_s"]
    assert trial_features([_cut(rec, 0.7)]).mean["cycle_time_s"] == pytest.approx(whole, rel=1e-3)
