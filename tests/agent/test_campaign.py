"""The campaign loop end to end on the simulated cell, with faults, kills and Ctrl-C."""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from cli_process import CliProcess, run_cli

from adapters.simulated import SimulatedCell
from agent import ax_engine
from agent.ax_engine import Optimizer
from agent.campaign import Campaign
from agent.cli import main
from agent.config import ConfigError, load_config
from agent.ledger import incumbent, load_campaign_config
from agent.proposers import Proposal
from agent.state import StateError, Trial, load_state, new_state

RUN = [sys.executable, "-m", "agent.cli", "run"]


def _flaky(log: Path, **options) -> str:
    opts = ", ".join(f"{k} = {json.dumps(v)}" for k, v in {"log": str(log), **options}.items())
    return f'kind = "python"\ntarget = "flaky_cell:FlakyCell"\noptions = {{ {opts} }}'


def _calls(log: Path) -> list[dict]:
    return [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []


def _assert_ledger_matches_ax(state) -> None:
    """The ledger rebuilds into an Ax experiment holding each trial once, as it ended."""
    client = Optimizer.rebuild(load_campaign_config(state, "<state>"), state.trials).ax
    ax_status = ax_engine.trial_statuses(client)
    completed = [t.ax_index for t in state.trials if t.status == "completed"]
    assert len(completed) == len(set(completed)), "a completed trial appears twice"
    for trial in state.trials:  # a trial abandoned by Ctrl-C is FAILED (not pending) in Ax, one
        expected = "failed" if trial.status == "abandoned" else trial.status  # refused: ABANDONED
        if trial.status == "failed" and not trial.attempts:
            expected = "abandoned"
        assert ax_status[trial.ax_index] == expected, f"trial {trial.index}"
    observed = ax_engine.observations(client)
    for trial in state.trials:
        if trial.status == "completed":
            assert observed[trial.ax_index]["vibration"][0] == pytest.approx(trial.mean["vibration"])


def test_short_campaign_beats_the_median_random_point(write_config, tmp_path):
    config = load_config(write_config(budget=12, initial=5, repeats=2))
    state = Campaign(config, tmp_path / "S.json").run()
    rec = state.recommendation
    assert len(state.counted()) == 12 and rec["feasible"]
    truth = SimulatedCell()
    t_rec, a_rec = truth.true_features([rec["v"], rec["a"], rec["j"]])
    rng = np.random.default_rng(1)
    box = np.array([[1000, 20000, 5e5], [3000, 80000, 2.5e6]])
    T, A = truth.true_features_many(box[0] + rng.random((300, 3)) * (box[1] - box[0]))
    assert t_rec <= 0.8 + 0.005
    assert a_rec < np.median(A[T <= 0.8])
    assert state.trials[-1].kind == "confirm" and state.trials[-1].predicted is not None
    # the model phase refits after every trial and keeps the fit: the incumbent is the model's
    assert state.model_fit["trials"] == [t.index for t in state.counted()]
    _assert_ledger_matches_ax(load_state(tmp_path / "S.json"))


def _measured(index: int, cycle_time_s: float, vibration: float) -> Trial:
    return Trial(index=index, kind="model", params={"v": 2000.0, "a": 5e4, "j": 1e6}, status="completed",
                 mean={"cycle_time_s": cycle_time_s, "vibration": vibration},
                 sem={"cycle_time_s": 1e-4, "vibration": 0.05})


def test_the_incumbent_is_the_feasible_trial_the_model_believes_best_not_the_luckiest_draw():
    state = new_state({})
    state.trials = [_measured(0, 0.70, 1.00), _measured(1, 0.70, 1.10), _measured(2, 0.90, 0.50)]
    assert incumbent(state, 0.8).index == 0  # no model fit yet: the measured means decide
    # the model pools trial 0's lucky low draw with its neighbours and believes trial 1 better;
    # trial 2 is lowest of all but misses Td
    state.model_fit = {"completed": 3, "trials": [0, 1, 2], "vibration_mean": [1.2, 1.05, 0.4]}
    assert incumbent(state, 0.8).index == 1
    # a fit that does not cover the completed trials (one more has completed since) is not used
    state.trials.append(_measured(3, 0.75, 1.5))
    assert incumbent(state, 0.8).index == 0


def _wait_for(predicate, what: str, timeout_s: float = 300.0) -> None:
    deadline = time.monotonic() + timeout_s  # a hang guard only; nothing is asserted on time
    while not predicate():
        assert time.monotonic() < deadline, f"gave up waiting for {what}"
        time.sleep(0.05)


def _running_after_a_completed(state_path: Path, log: Path, call: int) -> bool:
    """The ledger shows a trial running, a completed one before it, and the adapter is in ``call``."""
    if len(_calls(log)) < call or not state_path.exists():
        return False
    trials = load_state(state_path).trials
    running = [t for t in trials if t.status == "running"]
    return bool(running) and any(t.status == "completed" for t in trials[: running[0].index])


@pytest.mark.timeout(600)
def test_kill_minus_9_mid_trial_then_resume_reruns_it_and_loses_nothing(write_config, tmp_path):
    budget = 7
    log = tmp_path / "calls.jsonl"
    # The adapter stalls on three randomly chosen calls; each stall is where a kill -9 lands.
    # Calls are numbered across processes, and every kill costs one extra call (the re-run).
    rng = random.Random(4)
    stalls = sorted(rng.sample(range(2, 7), 3))
    slow_calls = [call + k for k, call in enumerate(stalls)]
    cfg = write_config(budget=budget, initial=5, repeats=1,
                       adapter=_flaky(log, sleep_s=600.0, slow_calls=slow_calls))
    state_path = tmp_path / "S.json"
    run = ["run", str(cfg), "--state", str(state_path), "--json"]
    killed: list[tuple[int, dict]] = []  # (ledger index, params) of each trial killed mid-run
    for call in slow_calls:
        proc = CliProcess(run)

        def stalled(proc: CliProcess = proc, call: int = call) -> bool:
            return proc.poll() is not None or _running_after_a_completed(state_path, log, call)

        _wait_for(stalled, f"call {call} running")
        assert proc.poll() is None, proc.communicate()[1]
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        state = load_state(state_path)  # every kill leaves a valid state file
        (running,) = [t for t in state.trials if t.status == "running"]
        on_adapter = _calls(log)[-1]
        assert {k: on_adapter[k] for k in "vaj"} == running.params  # killed mid-run of this trial
        killed.append((running.index, running.params))
    done = run_cli(run)
    assert done.returncode == 0, done.stderr
    state = load_state(state_path)
    assert len(state.counted()) == budget and json.loads(done.stdout)["trials"] == budget
    for index, params in killed:  # re-run on resume: the same row, its params, two runs
        trial = state.trials[index]
        assert trial.status == "completed" and trial.params == params and len(trial.attempts) == 2
        assert "interrupted" in trial.note
    assert [t.status for t in state.trials] == ["completed"] * len(state.trials)  # nothing lost
    runs = [tuple(c[k] for k in "vaj") for c in _calls(log)]
    assert len(runs) == sum(len(t.attempts) for t in state.trials)  # every adapter call is in the ledger
    _assert_ledger_matches_ax(state)  # and Ax has each completed trial exactly once
    assert not list(tmp_path.glob(".*.tmp"))


def test_adapter_errors_are_retried_recorded_and_the_campaign_goes_on(write_config, tmp_path):
    log = tmp_path / "calls.jsonl"
    cfg = write_config(budget=3, initial=3, repeats=1,
                       adapter=_flaky(log, fail_calls=[2, 3, 4, 6]))
    config = load_config(cfg)
    state = Campaign(config, tmp_path / "S.json").run()
    assert len(state.counted()) == 3
    failed = [t for t in state.trials if t.status == "failed"]
    retried = [t for t in state.trials if t.status == "completed" and len(t.attempts) == 2]
    assert len(failed) == 1 and "controller stopped answering" in failed[0].error
    assert len(failed[0].attempts) == 3  # max_retries = 2 by default: three runs in all
    assert len(retried) == 1 and retried[0].attempts[0].error
    assert len(_calls(log)) == 7


def test_a_plug_in_raising_runtime_error_is_a_failed_attempt_and_the_campaign_goes_on(write_config, tmp_path):
    log = tmp_path / "calls.jsonl"
    cfg = write_config(budget=3, initial=3, repeats=1,
                       adapter=_flaky(log, fail_calls=[2, 3, 4, 6], error="RuntimeError"))
    state = Campaign(load_config(cfg), tmp_path / "S.json").run()
    assert len(state.counted()) == 3
    failed, retried = state.trials[1], state.trials[3]
    assert failed.status == "failed" and len(failed.attempts) == 3
    assert failed.attempts[0].error == ("RuntimeError: vendor driver: servo amplifier not ready "
                                        "(test fault on call 2)")
    assert "RuntimeError: vendor driver" in failed.error and "\n" not in failed.error
    assert retried.status == "completed" and retried.attempts[0].error.startswith("RuntimeError")
    # After each unexpected exception the adapter was closed and built afresh: 1 + 4 adapters.
    assert len(Path(f"{log}.opened").read_text().splitlines()) == 5
    assert load_state(tmp_path / "S.json").trials[1].attempts[2].error.startswith("RuntimeError")


def test_a_failing_close_is_noted_not_raised(write_config, tmp_path):
    log = tmp_path / "calls.jsonl"
    cfg = write_config(budget=2, initial=2, repeats=1, adapter=_flaky(log, close_fails=True))
    state = Campaign(load_config(cfg), tmp_path / "S.json").run()
    assert len(state.counted()) == 2 and state.recommendation is not None
    saved = load_state(tmp_path / "S.json")
    assert any("closing the adapter failed: RuntimeError: vendor driver: handle already released" in e
               for e in saved.events)


def _cli(capsys: pytest.CaptureFixture, *args: str) -> tuple[int, str]:
    """Exit status and stderr of ``quietframe ARGS`` run in this process: the CLI's error paths
    need no process of their own, and each would spend seconds importing torch and Ax."""
    capsys.readouterr()
    code = main(list(args))
    return code, capsys.readouterr().err


def test_a_factory_that_raises_fails_the_attempts_and_stops_in_one_line(write_config, tmp_path, capsys):
    cfg = write_config(budget=3, initial=3, repeats=1,
                       adapter='kind = "python"\ntarget = "flaky_cell:BrokenFactory"')
    code, err = _cli(capsys, "run", str(cfg), "--state", str(tmp_path / "S.json"))
    assert code == 2, err
    assert err.strip().count("\n") == 0 and "Traceback" not in err
    assert "3 candidates failed in a row" in err
    assert "RuntimeError: vendor driver: no licence" in err
    state = load_state(tmp_path / "S.json")
    assert [t.status for t in state.trials] == ["failed"] * 3
    assert all(a.error == "RuntimeError: vendor driver: no licence found" for a in state.trials[0].attempts)


@pytest.mark.timeout(300)
def test_a_plug_in_that_always_raises_ends_in_one_line_with_debug_for_the_traceback(write_config, tmp_path,
                                                                                    capsys):
    log = tmp_path / "calls.jsonl"
    cfg = write_config(budget=3, initial=3, repeats=1,
                       adapter=_flaky(log, always_fail=True, error="RuntimeError"))
    run = ["run", str(cfg), "--state", str(tmp_path / "S.json")]
    code, err = _cli(capsys, *run)
    assert code == 2 and err.strip().count("\n") == 0, err
    assert "failed in a row" in err and "RuntimeError: vendor driver" in err
    code, debug = _cli(capsys, *run, "--debug")
    assert code == 2 and "Traceback (most recent call last)" in debug
    assert debug.strip().splitlines()[-1].startswith("quietframe: error: 3 candidates failed")
    assert [t.status for t in load_state(tmp_path / "S.json").trials] == ["failed"] * 6
    assert not any(t.status == "running" for t in load_state(tmp_path / "S.json").trials)


def test_an_adapter_that_always_fails_stops_the_campaign_cleanly(write_config, tmp_path, capsys):
    log = tmp_path / "calls.jsonl"
    cfg = write_config(budget=3, initial=3, repeats=1, adapter=_flaky(log, always_fail=True))
    code, err = _cli(capsys, "run", str(cfg), "--state", str(tmp_path / "S.json"))
    assert code == 2
    assert "failed in a row" in err and err.strip().count("\n") == 0
    state = load_state(tmp_path / "S.json")
    assert [t.status for t in state.trials] == ["failed"] * 3


def test_a_search_box_outside_the_safety_envelope_is_refused_at_start(write_config, tmp_path):
    cfg = write_config(budget=3, initial=3, repeats=1, extra="[safety]\nv_max = 2000.0")
    with pytest.raises(ConfigError, match=r"safety.v_max = 2000"):
        Campaign(load_config(cfg), tmp_path / "S.json")
    assert not (tmp_path / "S.json").exists()


def test_a_candidate_outside_the_envelope_never_reaches_the_adapter(write_config, tmp_path):
    log = tmp_path / "calls.jsonl"
    campaign = Campaign(load_config(write_config(budget=3, initial=3, repeats=1, adapter=_flaky(log))),
                        tmp_path / "S.json")
    (ax_index, params), = campaign.optimizer.propose(1)
    trial = campaign._new_trial(Proposal(ax_index, {**params, "v": 6000.0}, "model"))  # e.g. a hand-edit
    campaign.execute(trial, repeats=1)
    assert trial.status == "failed" and "safety.v_max = 5000" in trial.error and not trial.attempts
    assert _calls(log) == []
    assert ax_engine.trial_statuses(campaign.optimizer.ax)[ax_index] == "abandoned"
    assert load_state(tmp_path / "S.json").trials[0].status == "failed"


@pytest.mark.timeout(600)
def test_ctrl_c_abandons_the_running_trial_saves_and_exits_130(write_config, tmp_path, cli_env):
    log = tmp_path / "calls.jsonl"
    cfg = write_config(budget=3, initial=3, repeats=1, adapter=_flaky(log, sleep_s=30.0))
    state_path = tmp_path / "S.json"
    # A shell that starts a job in the background ignores SIGINT for it, and Python then installs
    # no KeyboardInterrupt handler: give the child the default, as a terminal would.
    proc = subprocess.Popen([*RUN, str(cfg), "--state", str(state_path)], env=cli_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    _wait_for(lambda: bool(_calls(log)) or proc.poll() is not None, "the first adapter call")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    state = load_state(state_path)
    assert state.trials[0].status == "abandoned" and "Ctrl-C" in state.trials[0].error
    _assert_ledger_matches_ax(state)


def test_broken_state_files_are_refused_and_left_untouched(write_config, tmp_path, capsys):
    cfg = write_config(budget=2, initial=2, repeats=1)
    state_path = tmp_path / "S.json"
    state_path.write_text('{"schema": 1, "created_at": "x", "upd')
    before = state_path.read_bytes()
    code, err = _cli(capsys, "run", str(cfg), "--state", str(state_path))
    assert code == 2 and "not valid JSON" in err
    assert state_path.read_bytes() == before


def test_resume_with_another_config_is_refused(write_config, tmp_path):
    state_path = tmp_path / "S.json"
    Campaign(load_config(write_config(budget=2, initial=2, repeats=1)), state_path).run()
    with pytest.raises(StateError, match="repeats differs"):
        Campaign(load_config(write_config(budget=2, initial=2, repeats=3)), state_path)


def test_raising_the_budget_continues_a_finished_campaign(write_config, tmp_path):
    state_path = tmp_path / "S.json"
    config = load_config(write_config(budget=2, initial=4, repeats=1))
    first = Campaign(config, state_path).run()
    assert len(first.counted()) == 2
    again = Campaign(config, state_path).run(budget=3)
    assert len(again.counted()) == 3
    assert [t.index for t in again.trials] == [0, 1, 2]


COARSE_GRID = "[grid]\nv = [1000.0, 3000.0, 2000.0]\na = [20000.0, 80000.0, 60000.0]\nj = [5e5, 2.5e6, 2e6]"


@pytest.mark.timeout(600)
def test_grid_baseline_completes_resumes_after_a_kill_and_recommends(write_config, tmp_path):
    cfg = write_config(budget=3, initial=3, repeats=1, extra=COARSE_GRID)
    state_path = tmp_path / "G.json"
    grid = ["grid", str(cfg), "--state", str(state_path), "--json"]
    proc = CliProcess(grid)
    _wait_for(lambda: state_path.exists() and len(load_state(state_path).counted()) >= 3,
              "three grid points")  # kill it once some grid points are in
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with pytest.raises(StateError, match="resume it with quietframe grid"):
        Campaign(load_config(cfg), state_path)
    done = run_cli(grid, timeout=300)
    assert done.returncode == 0, done.stderr
    state = load_state(state_path)
    kinds = [t.kind for t in state.trials]
    assert kinds.count("grid") == 8 and kinds[-1] == "confirm"
    points = {(t.params["v"], t.params["a"], t.params["j"]) for t in state.trials if t.kind == "grid"}
    assert len(points) == 8
    out = json.loads(done.stdout)
    assert out["trials"] == 9 and out["recommendation"]["feasible"]
    _assert_ledger_matches_ax(state)


def test_batch_mode_runs_q_candidates_per_proposal(write_config, tmp_path):
    cfg = write_config(budget=7, initial=3, repeats=1, extra="")
    config = load_config(cfg)
    config = config.model_copy(update={"campaign": config.campaign.model_copy(update={"batch_size": 2})})
    state = Campaign(config, tmp_path / "S.json").run()
    model = [t for t in state.trials if t.kind == "model"]
    assert len(state.counted()) == 7 and len(model) >= 2
    first_model = model[0].ax_index
    # the first two BoTorch trials were proposed together, before either had data
    assert model[1].ax_index == first_model + 1
    assert model[0].params != model[1].params
    _assert_ledger_matches_ax(load_state(tmp_path / "S.json"))


def test_early_stop_ends_the_search_and_still_polishes(write_config, tmp_path):
    # A tolerance no proposal can go below never stops; one every proposal is below always does.
    cfg = write_config(budget=12, initial=3, repeats=1,
                       extra="").read_text().replace("confirm_repeats", "early_stop_ei = 1e6\n"
                                                     "early_stop_trials = 2\nconfirm_repeats")
    path = tmp_path / "early.toml"
    path.write_text(cfg)
    state = Campaign(load_config(path), tmp_path / "S.json").run()
    kinds = [t.kind for t in state.trials]
    assert kinds == ["initial"] * 3 + ["model"] * 2 + ["confirm"]
    assert all(t.expected_improvement is not None for t in state.trials if t.kind == "model")
    assert any("early stop" in e for e in state.events)


def test_a_confirmation_for_another_td_is_not_this_runs(write_config, tmp_path):
    state_path = tmp_path / "S.json"
    path = write_config(budget=3, initial=3, repeats=1)  # plain: a quick polish, the same bookkeeping
    path.write_text(path.read_text().replace("[adapter]", 'surrogate = "plain"\n[adapter]'))
    config = load_config(path)
    Campaign(config, state_path).run()  # too small a budget to polish: no confirmation yet
    assert _confirm(config, state_path, 0.9).status == "completed"  # as polish --confirm --target 0.9
    # The Td = 0.9 confirmation neither stands in for this run's (Td = 0.8) nor is recommended
    # as the confirmed optimum; as measured data it may still be the best observed trial.
    state = Campaign(config, state_path).run(budget=5)
    confirms = [t for t in state.trials if t.kind == "confirm"]
    assert [t.predicted["td_s"] for t in confirms] == [0.9, 0.8]
    _assert_confirmed_only_by(state.recommendation, confirms[1].index)
    # Confirmations of other Tds after this run's do not undo it: nothing more is run.
    for td in (0.7, 0.9):
        _confirm(config, state_path, td)
    before = len(load_state(state_path).trials)
    again = Campaign(config, state_path).run(budget=5)
    assert len(again.trials) == before
    _assert_confirmed_only_by(again.recommendation, confirms[1].index)


def _confirm(config, state_path: Path, td_s: float):
    campaign = Campaign(config, state_path)
    return campaign.confirm(campaign.polish(td_s))


def _assert_confirmed_only_by(rec: dict, confirm_index: int) -> None:
    confirmed = rec["note"].startswith("GA optimum")
    assert confirmed == (rec["trial"] == confirm_index), rec


def test_the_state_keeps_the_budget_the_run_spent_to(write_config, tmp_path):
    from agent.report.data import ReportData
    from agent.report.html import render_html
    from agent.status import campaign_status

    state_path = tmp_path / "S.json"
    Campaign(load_config(write_config(budget=12, initial=3, repeats=1)), state_path).run(budget=4)
    assert load_state(state_path).budget == 4
    assert campaign_status(state_path)["budget"] == 4
    assert "4 completed of a budget of 4" in render_html(ReportData.load(state_path), [])


def test_cli_missing_module_is_one_line_and_debug_shows_the_traceback(write_config, tmp_path, cli_env):
    cfg = write_config(budget=3, adapter='kind = "python"\ntarget = "flaky_cell:BrokenFactory"\n'
                                         "options = { missing_sdk = true }")
    trial = [sys.executable, "-m", "agent.cli", "trial", str(cfg), "--v", "2000", "--a", "50000",
             "--j", "2e6"]
    proc = subprocess.run(trial, env=cli_env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith("quietframe: error: Python module quietframe_test_vendor_sdk is missing")
    debug = subprocess.run([*trial, "--debug"], env=cli_env, capture_output=True, text=True, timeout=120)
    assert debug.returncode == 2 and "ModuleNotFoundError" in debug.stderr and "Traceback" in debug.stderr


def test_cli_names_model_fitting_and_linear_algebra_failures_in_one_line():
    import torch
    from botorch.exceptions.errors import ModelFittingError
    from linear_operator.utils.errors import NotPSDError

    from agent.cli import _one_line

    with pytest.raises(torch.linalg.LinAlgError) as torch_error:
        torch.linalg.cholesky(torch.tensor([[-1.0]]))
    assert _one_line(torch_error.value).startswith("the surrogate model could not be fitted (_LinAlgError: ")
    with pytest.raises(np.linalg.LinAlgError) as numpy_error:  # a ValueError: its message says it all
        np.linalg.cholesky(np.array([[-1.0]]))
    assert _one_line(numpy_error.value) == "Matrix is not positive definite"
    for exc in (NotPSDError("Matrix not positive definite\nafter jitter"), ModelFittingError("no fit")):
        line = _one_line(exc)
        assert line.startswith(f"the surrogate model could not be fitted ({type(exc).__name__}: ")
        assert "\n" not in line
    assert _one_line(KeyError("x")).startswith("internal error KeyError: 'x' (rerun with --debug")
