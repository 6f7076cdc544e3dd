"""The objectives package's exported names, each module imported when one of its names is asked for."""

import importlib
import subprocess
import sys

import pytest

import objectives


def test_every_exported_name_is_its_modules_object():
    for module, names in objectives._NAMES_BY_MODULE.items():
        source = importlib.import_module(f"objectives.{module}")
        for name in names:
            assert getattr(objectives, name) is getattr(source, name)
    assert set(objectives.__all__) <= set(dir(objectives))
    with pytest.raises(AttributeError, match="no attribute 'DoorPaths'"):
        objectives.DoorPaths  # noqa: B018


def test_one_module_does_not_import_the_others():
    # The config imports objectives.path; scipy.signal (features, frame) costs a second.
    program = ("import sys, objectives.path; "
               "print('scipy.signal' in sys.modules, 'objectives.frame' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", program], check=True, capture_output=True, text=True)
    assert out.stdout.split() == ["False", "False"]
