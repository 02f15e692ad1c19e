"""The node runtime's pure parts: the topic table and the lockstep join of joint states."""

import logging
from collections import Counter
from types import SimpleNamespace
from typing import NamedTuple

import pytest

from shared import clock
from shared import messages as m
from shared.sync import StateJoin
from shared.topics import MESSAGE_TYPES, TOPICS, Topics, topic

LOG = logging.getLogger("test")


def state(seq: int, stamp: float):
    return SimpleNamespace(seq=seq, stamp=stamp)


class Msg(NamedTuple):
    stamp: float
    value: str = ""


msg = Msg


# --- the topic table -----------------------------------------------------------------------


def test_every_topic_key_routes_back_to_its_topic_and_message_type():
    topics = Topics("cell/a")
    for t in TOPICS:
        key = topics.key(t.name, "gripper" if t.per_service else "")
        found, service = topics.route(key)
        assert found is t and found.message is t.message
        assert service == ("gripper" if t.per_service else "")


def test_the_attribute_keys_are_the_table_keys():
    topics = Topics("cell/a")
    assert topics.joint_state == "cell/a/robot/joint_state"
    assert topics.hand_target == "cell/a/hand/target"
    assert topics.events("simbot") == "cell/a/events/simbot"
    assert topics.health("bridge") == "cell/a/health/bridge"
    assert MESSAGE_TYPES["joint_state"] is m.JointState
    assert topic("torque_command").control and not topic("alpha").control


def test_a_key_of_another_cell_or_no_topic_routes_nowhere():
    topics = Topics("cell/a")
    assert topics.route("cell/b/robot/joint_state") is None
    assert topics.route("cell/a/robot/nothing") is None
    with pytest.raises(KeyError, match="unknown topic 'nope'"):
        topics.key("nope")


# --- the lockstep join ---------------------------------------------------------------------


def lockstep(sync=("a", "b"), timeout_s=5.0):
    counts = Counter()
    join = StateJoin(("a", "b"), "lockstep", lambda n, k=1: counts.update({n: k}), LOG,
                     sync=sync, timeout_s=timeout_s)
    return join, counts


def test_lockstep_waits_for_every_synced_input_to_answer_the_previous_state():
    join, _ = lockstep()
    join.take_states([state(1, 0.001), state(2, 0.002)])
    first = join.next_state()
    assert first.seq == 1  # nothing to wait for before the first state
    join.done(first)
    assert join.next_state() is None  # neither input has answered t = 0.001 yet
    join.take("a", [msg(0.001, "a1")])
    assert join.next_state() is None  # b still has not
    join.take("b", [msg(0.001, "b1")])
    second = join.next_state()
    assert second.seq == 2


def test_lockstep_inputs_are_the_newest_stamped_at_or_before_the_previous_state():
    join, _ = lockstep()
    join.take_states([state(1, 0.001), state(2, 0.002)])
    join.done(join.next_state())
    # The producer ran ahead: its answer to t = 0.002 is already here.
    join.take("a", [msg(0.001, "a1"), msg(0.002, "a2")])
    join.take("b", [msg(0.001, "b1")])
    join.next_state()
    assert join.input("a").value == "a1" and join.input("b").value == "b1"


def test_lockstep_goes_on_without_an_input_after_the_time_out_and_counts_it():
    join, counts = lockstep(timeout_s=0.0)
    join.take_states([state(1, 0.001), state(2, 0.002)])
    join.done(join.next_state())
    join.take("a", [msg(0.001)])
    assert join.next_state().seq == 2
    assert counts["sync_timeout.b"] == 1 and counts["sync_timeout.a"] == 0


def test_an_input_not_synced_is_the_newest():
    join, _ = lockstep(sync=("a",))
    join.take_states([state(1, 0.001)])
    join.done(join.next_state())
    join.take("b", [msg(0.005, "late"), msg(0.009, "later")])
    assert join.input("b").value == "later"


def test_a_repeated_state_is_counted_and_a_seq_that_goes_back_is_a_restart():
    join, counts = lockstep()
    s = state(7, 0.007)
    join.done(s)
    assert join.repeat(state(7, 0.007)) and counts["repeated_states"] == 1
    assert not join.repeat(state(8, 0.008))
    assert join.went_back(state(3, 0.003)) and not join.went_back(state(9, 0.009))
    join.take("a", [msg(0.007)])
    join.reset()
    assert join.last is None and join.input("a") is None
    assert join.tracks["a"].watermark == float("-inf")


def test_realtime_answers_only_the_newest_state_and_counts_the_rest():
    counts = Counter()
    join = StateJoin(("a",), "realtime", lambda n, k=1: counts.update({n: k}), LOG,
                     sync=("a",))
    join.take_states([state(1, 0.001), state(2, 0.002), state(3, 0.003)])
    assert join.next_state().seq == 3 and join.next_state() is None
    assert counts["skipped_states"] == 2
    join.take("a", [msg(0.5, "new")])
    assert join.input("a").value == "new"  # no waiting in realtime, synced or not


def test_realtime_remote_inputs_are_restamped_into_the_robots_clock():
    join = StateJoin(("target",), "realtime", lambda *a: None, LOG, remote=("target",),
                     states_clock=True)
    now = clock.now()
    join.take_states([state(1, now - 100.0)])  # the robot's clock: 100 s behind ours
    join.take("target", [msg(now + 5.0)])  # the bridge's: 5 s ahead of ours
    stamp = join.input("target").stamp
    # In the robot's clock, less the crossings (a few ms at most here).
    assert stamp == pytest.approx(now - 100.0, abs=0.05)
