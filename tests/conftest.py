"""Shared test fixtures: the repository root and campaign configs written to tmp_path."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from hypothesis import settings

# The property tests draw the same examples on every run (a commit is green or not, whatever the
# day's random draw: a rare edge drawn once failed a clean-clone CI); `HYPOTHESIS_PROFILE=explore`
# draws afresh each run, to look for such edges on purpose.
settings.register_profile("derandomized", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "derandomized"))

ROOT = Path(__file__).resolve().parents[1]
PLUGINS = ROOT / "tests" / "plugins"
sys.path.insert(0, str(PLUGINS))


def campaign_toml(*, budget: int, repeats: int = 2, initial: int = 4, seed: int = 0,
                  td: float = 0.8, adapter: str = 'kind = "simulated"', extra: str = "") -> str:
    """A small campaign file on the default box of docs/method.md §8."""
    return f"""
[search]
v = [1000.0, 3000.0]
a = [20000.0, 80000.0]
j = [500000.0, 2500000.0]
[objective]
cycle_time_max_s = {td}
[campaign]
budget = {budget}
repeats = {repeats}
seed = {seed}
initial_trials = {initial}
confirm_repeats = {repeats}
[adapter]
{adapter}
{extra}
"""


def simulated_frame(*modes: tuple[float, float, float]) -> str:
    """The ``[adapter]`` body of a simulated cell whose frame has ``modes`` (Hz, ζ, gain)."""
    tables = "".join(f"[[adapter.options.frame.modes]]\nfreq_hz = {f}\ndamping = {z}\ngain = {g}\n"
                     for f, z, g in modes)
    return f'kind = "simulated"\n{tables}'


@pytest.fixture
def write_config(tmp_path: Path):
    def write(**kwargs) -> Path:
        path = tmp_path / "campaign.toml"
        path.write_text(campaign_toml(**kwargs))
        return path

    return write


@pytest.fixture
def cli_env() -> dict[str, str]:
    """Environment for a ``quietframe`` subprocess that can import the test plug-ins."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(PLUGINS), str(ROOT), env.get("PYTHONPATH", "")])
    return env
