"""HandoverSim's rules on synthetic contact streams: release, success, contact, drop,
timeout, and the approach time t_a."""

from __future__ import annotations

import pytest

from services.simbot.handoversim import Contacts, HandoverJudge

DT = 0.001


def feed(judge, t0, t1, left=False, right=False, hand=False, height=0.4):
    out = None
    t = t0
    while t < t1 - 1e-12:
        out = judge.step(Contacts(t, left, right, hand, height))
        t += DT
    return out


def test_release_after_0_1s_of_two_finger_contact_then_success_after_0_5s_held():
    judge = HandoverJudge()
    feed(judge, 0.0, 3.0)
    out = feed(judge, 3.0, 3.099, left=True, right=True)
    assert not out.released
    out = feed(judge, 3.099, 3.2, left=True, right=True)
    assert out.released and not out.done
    out = feed(judge, 3.2, 3.7, left=True, right=True)
    assert out.done and out.success and out.failure is None
    assert out.t_a == pytest.approx(3.0)  # when the fingers closed on the object
    assert out.t == pytest.approx(3.6, abs=2 * DT)  # 0.5 s after the release at 3.1 s


def test_one_finger_alone_never_releases():
    judge = HandoverJudge()
    out = feed(judge, 0.0, 5.0, left=True)
    assert not out.released and not out.done


def test_touching_the_hand_fails_at_once():
    judge = HandoverJudge()
    feed(judge, 0.0, 2.0)
    out = feed(judge, 2.0, 2.002, hand=True)
    assert out.done and not out.success and out.failure == "contact"
    assert judge.step(Contacts(2.5, True, True, False, 0.4)) is out  # the verdict stands


def test_an_object_that_falls_after_the_release_is_a_drop():
    judge = HandoverJudge()
    feed(judge, 0.0, 0.2, left=True, right=True)  # released at 0.1 s
    out = feed(judge, 0.2, 0.3, height=0.38)       # slipping, 2 cm lower: not yet
    assert not out.done
    out = feed(judge, 0.3, 0.4, height=0.30)
    assert out.done and out.failure == "drop"


def test_a_grip_interrupted_before_0_5s_must_start_its_count_again():
    judge = HandoverJudge()
    feed(judge, 0.0, 0.3, left=True, right=True)
    feed(judge, 0.3, 0.31)  # contact lost briefly, object still in place
    out = feed(judge, 0.31, 0.7, left=True, right=True)
    assert not out.done
    out = feed(judge, 0.7, 0.85, left=True, right=True)
    assert out.success


def test_no_handover_by_13s_is_a_timeout():
    judge = HandoverJudge()
    out = feed(judge, 0.0, 13.01)
    assert out.done and out.failure == "timeout" and out.t_a is None
