"""Safety envelope: limits, refusals and config parsing (adapters/envelope.py)."""

from __future__ import annotations

import logging

import pytest

from adapters.contract import AdapterError, MotionParams
from adapters.envelope import (
    DEFAULT_A_MAX_MM_S2,
    DEFAULT_J_MAX_MM_S3,
    DEFAULT_V_MAX_MM_S,
    EnvelopeViolation,
    SafetyEnvelope,
)

CASE_B = MotionParams(2000.0, 50000.0, 2.5e6)


def test_defaults_are_the_paper_robot_limits() -> None:
    env = SafetyEnvelope()
    assert (env.v_max, env.a_max, env.j_max) == (DEFAULT_V_MAX_MM_S, DEFAULT_A_MAX_MM_S2, DEFAULT_J_MAX_MM_S3)
    assert (env.v_max, env.a_max) == (5000.0, 100000.0)
    env.check(CASE_B)
    assert env.contains(CASE_B)


@pytest.mark.parametrize(
    ("params", "parameter", "key"),
    [
        (MotionParams(6000.0, 50000.0, 1e6), "v", "v_max"),
        (MotionParams(2000.0, 150000.0, 1e6), "a", "a_max"),
        (MotionParams(2000.0, 50000.0, 9e6), "j", "j_max"),
    ],
)
def test_robot_limit_violation_names_parameter_value_and_limit(
    params: MotionParams, parameter: str, key: str
) -> None:
    env = SafetyEnvelope()
    with pytest.raises(EnvelopeViolation) as info:
        env.check(params)
    err = info.value
    assert isinstance(err, AdapterError)
    assert (err.parameter, err.key) == (parameter, key)
    assert err.value == getattr(params, parameter)
    assert err.limit == getattr(env, key)
    message = str(err)
    assert "\n" not in message
    assert f"{parameter} = {err.value:g}" in message
    assert f"safety.{key} = {err.limit:g}" in message


def test_the_boundary_itself_is_allowed() -> None:
    SafetyEnvelope().check(MotionParams(5000.0, 100000.0, DEFAULT_J_MAX_MM_S3))


def test_cell_limits_tighten_and_are_named() -> None:
    env = SafetyEnvelope(cell_v_max=3000.0, cell_j_max=2e6)
    assert env.upper("v") == (3000.0, "cell_v_max")
    assert env.upper("a") == (100000.0, "a_max")
    with pytest.raises(EnvelopeViolation, match=r"cell limit safety\.cell_v_max = 3000") as info:
        env.check(MotionParams(3500.0, 50000.0, 1e6))
    assert info.value.key == "cell_v_max"


def test_every_violation_on_one_line() -> None:
    env = SafetyEnvelope(cell_a_max=40000.0)
    with pytest.raises(EnvelopeViolation) as info:
        env.check(MotionParams(9000.0, 50000.0, 1e7))
    message = str(info.value)
    assert "\n" not in message
    assert "v = 9000" in message and "a = 50000" in message and "j = 1e+07" in message
    assert info.value.parameter == "v"
    assert len(env.violations(MotionParams(9000.0, 50000.0, 1e7))) == 3


def test_minimums() -> None:
    env = SafetyEnvelope(v_min=500.0, j_min=1e5)
    with pytest.raises(EnvelopeViolation, match=r"below safety\.v_min = 500") as info:
        env.check(MotionParams(400.0, 50000.0, 1e6))
    assert info.value.limit == 500.0
    env.check(MotionParams(500.0, 50000.0, 1e5))


def test_refusal_is_logged(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="quietframe.safety"), pytest.raises(EnvelopeViolation):
        SafetyEnvelope().check(MotionParams(6000.0, 50000.0, 1e6))
    assert "refused" in caplog.text and "v = 6000" in caplog.text


def test_non_finite_value_is_refused_even_if_motion_params_was_bypassed() -> None:
    params = MotionParams(1000.0, 20000.0, 1e6)
    object.__setattr__(params, "v", float("nan"))
    with pytest.raises(EnvelopeViolation, match="not a positive finite"):
        SafetyEnvelope().check(params)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"v_max": -1.0}, r"safety\.v_max must be > 0"),
        ({"a_max": float("inf")}, r"safety\.a_max must be a finite"),
        ({"j_max": "big"}, r"safety\.j_max must be a finite"),
        ({"v_min": -5.0}, r"safety\.v_min must be >= 0"),
        ({"cell_v_max": 6000.0}, r"safety\.cell_v_max = 6000 .* looser"),
        ({"v_min": 4000.0, "cell_v_max": 3000.0}, r"safety\.v_min = 4000 .* above safety\.cell_v_max"),
        ({"a_max": True}, r"safety\.a_max"),
    ],
)
def test_bad_limits_are_value_errors_naming_the_key(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        SafetyEnvelope(**kwargs)


def test_frozen() -> None:
    env = SafetyEnvelope()
    with pytest.raises(AttributeError):
        env.v_max = 1.0  # type: ignore[misc]


def test_from_config_whole_config_table_and_defaults() -> None:
    config = {"campaign": {"seed": 0}, "safety": {"v_max": 4000, "j_max": 3e6, "cell_a_max": 60000.0}}
    env = SafetyEnvelope.from_config(config)
    assert (env.v_max, env.a_max, env.j_max, env.cell_a_max) == (4000.0, 100000.0, 3e6, 60000.0)
    assert isinstance(env.v_max, float)
    assert SafetyEnvelope.from_config(config["safety"]) == env
    assert SafetyEnvelope.from_config({"campaign": {"seed": 0}}) == SafetyEnvelope()
    assert SafetyEnvelope.from_config({"safety": None}) == SafetyEnvelope()
    assert SafetyEnvelope.from_config(env.as_dict()) == env


def test_from_config_unknown_key_named() -> None:
    with pytest.raises(ValueError, match=r"safety\.vmax is not a known key"):
        SafetyEnvelope.from_config({"safety": {"vmax": 4000.0}})
    with pytest.raises(ValueError, match="safety must be a table"):
        SafetyEnvelope.from_config({"safety": [1, 2]})
