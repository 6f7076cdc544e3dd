"""Config files: complete with the fixed keys only; one-line errors naming key and file."""

from pathlib import Path

import pytest

from agent.config import ConfigError, load_config

ROOT = Path(__file__).resolve().parents[2]

MINIMAL = """
[search]
v = [1000.0, 3000.0]
a = [20000.0, 80000.0]
j = [500000.0, 2500000.0]
[objective]
cycle_time_max_s = 0.8
[campaign]
budget = 20
repeats = 4
seed = 0
[adapter]
kind = "simulated"
[adapter.options]
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


def test_shipped_configs_load():
    for name in ("sim.toml", "paper_grid.toml"):
        load_config(ROOT / "configs" / name)
    assert len(load_config(ROOT / "configs" / "paper_grid.toml").grid.points()) == 315


def test_fixed_keys_alone_are_a_complete_config(tmp_path):
    config = load_config(_write(tmp_path, MINIMAL))
    assert config.objective.cycle_time_max_s == 0.8
    assert config.cell.n_cycles == 4 and config.safety.v_max == 5000.0


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (("budget = 20", "bugdet = 20"), "campaign.bugdet: unknown key"),
        (("budget = 20", 'budget = "many"'), "campaign.budget"),
        (("v = [1000.0, 3000.0]", "v = [3000.0, 1000.0]"), "search"),
        (('kind = "simulated"', 'kind = "robot"'), "adapter.kind"),
        (('kind = "simulated"', 'kind = "python"'), "target"),
        (("[objective]", "[objective\n"), "not valid TOML"),
    ],
)
def test_bad_configs_name_the_key_and_the_file(tmp_path, edit, expected):
    path = _write(tmp_path, MINIMAL.replace(*edit))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert expected in message and str(path) in message and "\n" not in message


def test_missing_file_is_one_line(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "nope.toml")
