"""Which launcher a process must not outlive (``procutil.parent_to_outlive``, pure): the real-process cases are
tests/test_processes_launcher.py (``up`` killed outright) and tests/test_testing_plugin.py (the kit's pytest)."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from qdelay_sitl.procutil import PARENT_PID_ENV, child_env, parent_to_outlive

pids = st.integers(min_value=2, max_value=4_194_304)


@given(pids)
def test_given_the_launcher_named_is_the_parent_then_it_is_watched(ppid):
    assert parent_to_outlive({PARENT_PID_ENV: str(ppid)}, ppid, lambda _: True) == ppid


@given(pids, pids)
def test_given_a_launcher_alive_but_not_the_parent_then_the_environment_was_inherited_and_nothing_is_watched(
        named, ppid):
    if named != ppid:
        assert parent_to_outlive({PARENT_PID_ENV: str(named)}, ppid, lambda _: True) is None


@given(pids, pids)
def test_given_the_launcher_named_is_gone_already_then_it_is_returned_so_the_process_stops_at_once(named, ppid):
    assert parent_to_outlive({PARENT_PID_ENV: str(named)}, ppid, lambda _: False) == named


@given(st.one_of(st.just(""), st.just("-3"), st.just("abc"), st.just(" 12")))
def test_given_no_or_a_malformed_launcher_pid_then_nothing_is_watched(raw):
    assert parent_to_outlive({}, 7, lambda _: True) is None
    assert parent_to_outlive({PARENT_PID_ENV: raw}, 7, lambda _: True) is None


def test_a_childs_environment_names_this_process_and_keeps_the_rest():
    import os

    env = child_env({"A": "1", PARENT_PID_ENV: "999999"})
    assert env == {"A": "1", "PYTHONUNBUFFERED": "1", PARENT_PID_ENV: str(os.getpid())}
