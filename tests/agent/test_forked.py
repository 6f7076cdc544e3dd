"""Jobs in forked processes (agent.forked): results, errors and dead children, with real forks."""

import multiprocessing
import os
import signal
import time

import pytest

from agent.forked import ForkedJobError, run_forked


def test_each_job_but_the_last_runs_in_a_child_and_the_results_come_back_in_order():
    parent = os.getpid()
    pids = run_forked([os.getpid, os.getpid, os.getpid])
    assert pids[-1] == parent
    assert len(set(pids)) == 3  # two children of their own


def test_a_child_sees_this_process_s_memory_and_its_changes_stay_there():
    seen = [1, 2, 3]

    def grow() -> int:
        seen.append(4)
        return len(seen)

    assert run_forked([grow, grow]) == [4, 4]
    assert seen == [1, 2, 3, 4]  # the last job's change only: it ran here


def test_a_child_s_exception_is_raised_here_with_its_type_and_message():
    def fails() -> None:
        raise ValueError("no feasible point")

    with pytest.raises(ValueError, match="no feasible point"):
        run_forked([fails, lambda: 1])


def test_the_first_job_s_exception_wins_and_every_job_ends_first():
    def fails(message: str):
        def job() -> None:
            raise KeyError(message)
        return job

    with pytest.raises(KeyError, match="first"):
        run_forked([lambda: 0, fails("first"), fails("second")])


def test_a_child_that_dies_without_an_answer_is_a_one_line_error_naming_its_exit():
    def killed() -> None:
        os.kill(os.getpid(), signal.SIGKILL)

    with pytest.raises(ForkedJobError, match=r"exit code -9 before sending its result"):
        run_forked([killed, lambda: 1])
    with pytest.raises(ForkedJobError, match=r"exit code 3 "):
        run_forked([lambda: os._exit(3), lambda: 1])


def test_a_result_that_does_not_pickle_is_an_error_not_a_hang():
    with pytest.raises(ForkedJobError, match="could not be sent back"):
        run_forked([lambda: (lambda: None), lambda: 1])


def test_a_job_s_own_jobs_run_in_its_process_one_after_the_other():
    def nested() -> list[int]:
        return run_forked([os.getpid, os.getpid])

    inner, here = run_forked([nested, nested])
    assert len(set(inner)) == 1 and inner[0] != os.getpid()  # both in the child, none forked again
    assert len(set(here)) == 2 and here[-1] == os.getpid()  # this process still forks


def test_a_child_ignores_ctrl_c_which_the_parent_handles_for_the_whole_group():
    def interrupted() -> str:
        os.kill(os.getpid(), signal.SIGINT)  # as a Ctrl-C sends it to every process of the group
        return "finished"

    assert run_forked([interrupted, lambda: "here"]) == ["finished", "here"]


def test_one_job_runs_here():
    assert run_forked([os.getpid]) == [os.getpid()]
    assert run_forked([]) == []


_INTERRUPT_AT_FORK: list[bool] = []  # armed by the test below; the at-fork handler stays registered


def _interrupt_in_the_fork() -> None:
    if _INTERRUPT_AT_FORK:
        _INTERRUPT_AT_FORK.clear()
        signal.raise_signal(signal.SIGINT)


os.register_at_fork(after_in_parent=_interrupt_in_the_fork)


def test_a_ctrl_c_inside_the_fork_is_raised_after_it_not_lost():
    """A Ctrl-C that lands while os.fork runs its at-fork handlers (Python code, whose exceptions
    os.fork prints and drops) ends run_forked with KeyboardInterrupt, its child stopped; before,
    the jobs ran on to their end. Python's own SIGINT handler installed (a test run started in
    the background inherits SIGINT ignored)."""
    ran: list[str] = []
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _INTERRUPT_AT_FORK.append(True)
        with pytest.raises(KeyboardInterrupt):
            # The child waits a while: without the fix the test fails (does not hang).
            run_forked([lambda: time.sleep(3), lambda: ran.append("here")])
    finally:
        _INTERRUPT_AT_FORK.clear()
        signal.signal(signal.SIGINT, previous)
    assert ran == []  # raised before this process's own job
    assert multiprocessing.active_children() == []  # the child was stopped and reaped


def test_a_child_that_never_answers_has_its_job_run_here(monkeypatch, caplog):
    """A child stuck for good (as one whose fork copied a lock another thread held) is stopped once
    the patience after this process's own job is spent, and its job runs here: the same results,
    a warning, no child left."""
    from agent import forked

    monkeypatch.setattr(forked, "PATIENCE_MIN_S", 0.5)
    monkeypatch.setattr(forked, "PATIENCE_FACTOR", 0.0)

    def stuck_in_a_child() -> int:
        if forked._in_forked_job:
            time.sleep(3600)
        return 7

    assert run_forked([stuck_in_a_child, lambda: 8]) == [7, 8]
    assert "did not answer in time; its job runs here instead" in caplog.text
    assert multiprocessing.active_children() == []
