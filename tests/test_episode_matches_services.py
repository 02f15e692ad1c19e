"""The bench measures what users run: the in-process episode and the services over Zenoh
(lockstep, every service its own process) give the same handover, to the tick.

The episode runs the same simbot, controller and gripper module nodes as the services, on
an in-process bus in the lockstep order instead of over Zenoh (handover/episode.py); if
the order in process, or what a node sees at a tick over Zenoh, drifts from the other's,
the outcome or t_a moves and this fails.
"""

from __future__ import annotations

import pytest

from handover.bench.plan import bring_for
from handover.demo import run_handover
from handover.episode import run_episode

TICK_S = 0.001

# Both profiles, every object; with tests/test_handover_e2e.py every object after both
# kinds of move.
CASES = [
    ("authoritative", "cardboard_box", "translation", 1),
    ("authoritative", "banana", "after_activation", 3),
    ("cooperative", "plastic_cup", "rotation", 7),  # the robot asks, the person answers
    ("cooperative", "spoon", "translation", 4),
]


@pytest.mark.e2e
@pytest.mark.parametrize("profile, obj, motion, seed", CASES)
def test_the_episode_and_the_lockstep_services_give_the_same_handover_to_the_tick(
        tmp_path, profile, obj, motion, seed):
    episode = run_episode(obj, motion, seed, profile, bring=bring_for(profile))
    services = run_handover(obj, motion, seed, profile, tmp_path, 300.0, "lockstep",
                            record=False)
    assert services["success"] and episode.success, (services, episode)
    assert services["failure"] == episode.failure
    assert episode.t_a_s is not None and services["t_a_s"] is not None
    assert round(services["t_a_s"] / TICK_S) == round(episode.t_a_s / TICK_S)
    if (obj, seed) == ("plastic_cup", 7):  # the ask and the answer crossed Zenoh too
        assert any("bring the object closer (ask 1)" in reason
                   for _, _, reason in episode.transitions)
