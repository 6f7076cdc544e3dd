"""``load_adapter``: builtin kinds, third-party plug-ins, and one-line errors naming the target."""

import pytest

from adapters import load_adapter
from adapters.simulated import SimulatedCell


def test_simulated_kind_from_a_whole_config():
    adapter = load_adapter({"adapter": {"kind": "simulated", "options": {}}, "campaign": {"seed": 3}})
    assert isinstance(adapter, SimulatedCell) and adapter.seed == 3
    adapter.close()


def test_python_kind_calls_the_factory_with_its_options(tmp_path):
    log = tmp_path / "calls.jsonl"
    adapter = load_adapter({"kind": "python", "target": "flaky_cell:FlakyCell",
                            "options": {"log": str(log), "sleep_s": 0.0}})
    assert adapter.log == log and adapter.sleep_s == 0.0


@pytest.mark.parametrize(
    ("section", "needle"),
    [
        ({"kind": "python", "target": "no_such_module:Thing"}, "'no_such_module:Thing' cannot be imported"),
        ({"kind": "python", "target": "flaky_cell"}, "must look like 'package.module:Factory'"),
        ({"kind": "python", "target": "flaky_cell:Missing"}, "no callable 'Missing'"),
        ({"kind": "python", "target": "flaky_cell:NoRunTrial"}, "no run_trial/close"),
        ({"kind": "python", "target": "flaky_cell:FlakyCell", "options": {"bogus": 1}},
         "rejected its options"),
        ({"kind": "python"}, "needs target"),
        ({"kind": "robot"}, "unknown adapter kind 'robot'"),
        ({"kind": "simulated", "options": {"frame": {"modes": "x"}}}, "adapter.options.frame.modes"),
    ],
)
def test_bad_adapters_are_one_line_errors_naming_the_target(section, needle):
    with pytest.raises(ValueError) as info:
        load_adapter({"adapter": section})
    assert needle in str(info.value) and "\n" not in str(info.value)
