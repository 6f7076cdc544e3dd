"""Full-length campaigns (``pytest -m slow``): the README's default run and the emulated rig."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

from adapters.simulated import SimulatedCell

pytestmark = [pytest.mark.slow, pytest.mark.timeout(3600)]


def _run(config, state, env):
    proc = subprocess.run([sys.executable, "-m", "agent.cli", "run", str(config), "--state", str(state),
                           "--json"], env=env, capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_default_campaign_finds_a_quiet_feasible_motion(tmp_path, cli_env):
    out = _run(ROOT / "configs" / "sim.toml", tmp_path / "S.json", cli_env)
    rec = out["recommendation"]
    assert out["trials"] == 20 and rec["feasible"]
    truth = SimulatedCell()
    t_rec, a_rec = truth.true_features([rec["v"], rec["a"], rec["j"]])
    rng = np.random.default_rng(0)
    box = np.array([[1000, 20000, 5e5], [3000, 80000, 2.5e6]])
    T, A = truth.true_features_many(box[0] + rng.random((2000, 3)) * (box[1] - box[0]))
    assert t_rec <= 0.8 + 0.005
    assert a_rec <= np.quantile(A[T <= 0.8], 0.1)  # among the best 10 % of feasible motions


def test_full_campaign_through_the_emulated_rig(tmp_path, cli_env):
    out = _run(ROOT / "configs" / "keba-emulated.toml", tmp_path / "K.json", cli_env)
    assert out["trials"] == 20 and out["recommendation"]["feasible"]
