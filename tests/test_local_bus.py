"""The in-process bus (shared.bus.local): nodes of the cell in one process, the messages
passed as objects, in order, and bad ones refused and counted as over Zenoh."""

import threading

import numpy as np
import pytest

from services.controller.service import ControllerService
from services.gripper.service import GripperService
from shared import messages as m
from shared.bus.local import LocalBus
from shared.node import Node
from shared.params import load_profile
from shared.robot import READY_Q
from shared.topics import Topics

TOPICS = Topics("cell/local")


class Listener(Node):
    NAME = "listener"

    def __init__(self, bus) -> None:
        super().__init__(bus, TOPICS)
        self.box = self.inbox("alpha")
        self.status = self.outlet("control_status")

    def poll_once(self) -> bool:
        return False


def alpha(stamp: float) -> m.Alpha:
    return m.Alpha(stamp=stamp, alpha=0.1, shift=0.0, shift_x=0.0, posture=False, tilt=False)


def test_a_message_arrives_as_the_same_object_in_order_and_counted():
    bus = LocalBus()
    node = Listener(bus)
    pub = node.publisher("alpha")
    sent = [alpha(0.001 * i) for i in range(3)]
    for msg in sent:
        pub.put(msg)
    got = node.box.drain()
    assert [g is s for g, s in zip(got, sent)] == [True, True, True]
    assert node.counters.get("received.alpha") == 3


def test_bytes_and_objects_of_another_type_are_refused_and_counted():
    bus = LocalBus()
    node = Listener(bus)
    pub = node.publisher("alpha")
    pub.put(b"\x93not a message")
    pub.put(m.TorqueCommand(stamp=0.0, seq=0, tau=np.zeros(7)))
    pub.put(alpha(0.0).encode())  # bytes of the right type decode, as over Zenoh
    got = node.box.drain()
    assert len(got) == 1 and got[0].alpha == pytest.approx(0.1)
    assert node.counters.get("rejected.alpha") == 2
    assert "TorqueCommand" in node.counters.last_error


def test_an_outlet_knows_whether_anyone_subscribes_and_the_health_token_is_the_nodes():
    bus = LocalBus()
    node = Listener(bus)
    assert not node.status.wanted
    box = node.inbox("control_status")
    assert node.status.wanted
    box.close()
    assert not node.status.wanted
    node.announce()
    assert TOPICS.alive("listener") in bus.tokens
    node.close()
    assert TOPICS.alive("listener") not in bus.tokens


def test_a_publisher_reaches_whoever_subscribes_at_each_put():
    """A subscriber that comes after a publisher's first put gets its later ones; one
    that left gets none."""
    bus = LocalBus()
    node = Listener(bus)
    pub = node.publisher("alpha")
    pub.put(alpha(0.0))
    late = node.inbox("alpha")
    pub.put(alpha(0.001))
    assert [a.stamp for a in late.drain()] == [0.001]
    assert [a.stamp for a in node.box.drain()] == [0.0, 0.001]
    node.box.close()
    pub.put(alpha(0.002))
    assert node.box.drain() == [] and [a.stamp for a in late.drain()] == [0.002]


def test_a_subscription_under_a_prefix_sees_every_key_below_it():
    bus = LocalBus()
    everything = bus.declare_subscriber(TOPICS.everything)
    Listener(bus).publisher("alpha").put(alpha(0.0))
    assert isinstance(everything.try_recv(), m.Alpha)


def test_the_controller_and_the_gripper_module_answer_a_joint_state_on_the_local_bus():
    """The service nodes themselves, in lockstep on one bus: a joint state in, a torque
    and alpha for it out, without a thread or a byte encoded."""
    bus, profile = LocalBus(), load_profile("authoritative")
    controller = ControllerService(bus, TOPICS, profile.controller, "lockstep",
                                   sync=("hand_target", "alpha"))
    gripper = GripperService(bus, TOPICS, profile, "lockstep")
    probe = Listener(bus)
    torques, alphas = probe.inbox("torque_command"), probe.inbox("alpha")
    state = m.JointState(stamp=0.0, seq=0, q=np.array(READY_Q),
                         dq=np.zeros(7), tau=np.zeros(7), tau_ext=np.zeros(7), gripper_width=0.08,
                         robot_adds_gravity=False, holding=False)
    probe.publisher("joint_state").put(state)
    assert controller.poll_once() and gripper.poll_once()
    (tau,), (a,) = torques.drain(), alphas.drain()
    assert tau.seq == 0 and np.all(np.isfinite(tau.tau)) and a.stamp == 0.0
    stop = threading.Event()
    stop.set()
    controller.run(stop)  # the runtime's loop, stopped: closes with a health report
    assert controller.counters.get("received.joint_state") == 1
