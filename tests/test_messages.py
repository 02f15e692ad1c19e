"""Wire messages and parameter files: round trips, and strict rejection with reasons."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from shared import messages as m
from shared.bus import load_bus_config
from shared.params import ConfigError, load_profile, parse_override
from shared.topics import MESSAGE_TYPES, Topics


def joint_state(**changes) -> m.JointState:
    fields = dict(stamp=1.25, seq=7, q=np.arange(7) * 0.1, dq=np.zeros(7), tau=np.ones(7),
                  gripper_width=0.08, robot_adds_gravity=False, holding=False)
    fields.update(changes)
    return m.JointState(**fields)


def body_of(msg: m.Message) -> dict:
    return msgpack.unpackb(msg.encode())


def test_joint_state_round_trips_exactly():
    msg = joint_state()
    back = m.JointState.decode(msg.encode())
    assert back.seq == 7 and back.stamp == 1.25
    assert np.array_equal(back.q, msg.q) and np.array_equal(back.tau, msg.tau)


def test_hand_target_round_trips_with_unit_quaternions():
    msg = m.HandTarget(stamp=0.5, grasp_pose=[0.5, 0, 0.3, 0, 1, 0, 0], twist=np.zeros(6),
                       palm_pose=[0.6, 0, 0.2, 0, 0, 0, 1], tracking=True, object="box")
    back = m.HandTarget.decode(msg.encode())
    assert back.object == "box" and np.allclose(back.grasp_pose, msg.grasp_pose)


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda b: b.update(q=np.full(7, np.nan).tobytes()), "q: contains non-finite"),
        (lambda b: b.update(dq=np.zeros(6).tobytes()), "dq: 6 values"),
        (lambda b: b.update(tau=b"\x00" * 13), "tau: 13 bytes"),
        (lambda b: b.update(stamp=math.inf), "stamp: not finite"),
        (lambda b: b.update(seq=-1), "seq: expected a non-negative integer"),
        (lambda b: b.update(holding="yes"), "holding: expected true/false"),
        (lambda b: b.pop("q"), "missing field q"),
        (lambda b: b.update(extra=1), "unknown field extra"),
        (lambda b: b.update(_t="TorqueCommand"), "message type is 'TorqueCommand'"),
        (lambda b: b.update(_v=99), "schema version 99"),
    ],
)
def test_malformed_joint_states_are_rejected_with_a_reason(mutate, reason):
    body = body_of(joint_state())
    mutate(body)
    with pytest.raises(m.MessageError, match=reason.replace("(", r"\(")):
        m.JointState.decode(msgpack.packb(body, use_bin_type=True))


@pytest.mark.parametrize(
    "payload, reason",
    [
        (b"", "not msgpack"),
        (b"\xc1\xff\x00garbage", "not msgpack"),
        (msgpack.packb([1, 2, 3]), "expected a map"),
        (b"x" * (m.MAX_MESSAGE_BYTES + 1), "exceeds"),
        (joint_state().encode()[:-5], "not msgpack"),  # truncated
    ],
)
def test_garbage_payloads_are_rejected(payload, reason):
    with pytest.raises(m.MessageError, match=reason):
        m.JointState.decode(payload)


def test_a_pose_must_carry_a_unit_quaternion():
    with pytest.raises(m.MessageError, match="quaternion norm"):
        m.HandTarget(stamp=0.0, grasp_pose=[0, 0, 0, 0, 0, 0, 0], twist=np.zeros(6),
                     palm_pose=[0, 0, 0, 0, 0, 0, 1], tracking=True)


def test_a_service_cannot_build_a_message_its_peers_would_reject():
    with pytest.raises(m.MessageError, match="tau: contains non-finite"):
        m.TorqueCommand(stamp=0.0, seq=0, tau=[0, 0, 0, np.nan, 0, 0, 0])
    with pytest.raises(m.MessageError, match="speed"):
        m.GripperCommand(stamp=0.0, seq=0, action="move", width=0.04, speed=0.5, force=10)
    with pytest.raises(m.MessageError, match="action"):
        m.GripperCommand(stamp=0.0, seq=0, action="crush", width=0.04, speed=0.05, force=10)


def test_every_topic_key_sits_under_the_prefix_and_has_a_message_type():
    topics = Topics("handover/cell-2")
    for name, msg_type in MESSAGE_TYPES.items():
        key = getattr(topics, name)
        assert key.startswith("handover/cell-2/")
        assert issubclass(msg_type, m.Message)
    assert len({getattr(topics, n) for n in MESSAGE_TYPES}) == len(MESSAGE_TYPES)
    with pytest.raises(ValueError, match="prefix"):
        Topics("handover/*")


def test_profile_errors_name_the_bad_key():
    with pytest.raises(ConfigError, match="controller.spring_main.kk: unknown key"):
        load_profile(overrides={"controller.spring_main.kk": 1.0})
    with pytest.raises(ConfigError, match=r"controller.damper.c1 = -1.0: must be >= 0"):
        load_profile(overrides={"controller.damper.c1": -1.0})
    with pytest.raises(ConfigError, match="controller.alpha: expected a number"):
        load_profile(overrides={"controller.alpha": "ten"})
    with pytest.raises(ConfigError,
                       match=r"controller.joint_damping.max_torque = \(1.0, 2.0\): needs 7"):
        load_profile(overrides={"controller.joint_damping.max_torque": [1.0, 2.0]})
    with pytest.raises(ConfigError, match="profile 'nosuch' not found"):
        load_profile("nosuch")


def test_command_line_overrides_parse_as_toml_values():
    assert parse_override("controller.spring_main.k=30") == ("controller.spring_main.k", 30)
    assert parse_override("controller.gravity=off") == ("controller.gravity", "off")
    assert load_profile(overrides=dict([parse_override("controller.alpha=0.05")])) \
        .controller.alpha == 0.05


def test_bus_config_file_is_validated(tmp_path):
    good = tmp_path / "bus.toml"
    good.write_text('[bus]\nmode = "client"\nconnect = ["tcp/10.0.0.2:7447"]\n'
                    'prefix = "handover/lab"\n')
    cfg = load_bus_config(good)
    assert cfg.mode == "client" and cfg.connect == ("tcp/10.0.0.2:7447",)
    bad = tmp_path / "bad.toml"
    bad.write_text('[bus]\nmode = "hub"\n')
    with pytest.raises(ConfigError, match="mode"):
        load_bus_config(bad)
    bad.write_text('[bus]\nconect = []\n')
    with pytest.raises(ConfigError, match="bus.conect: unknown key"):
        load_bus_config(bad)


def test_shipped_bus_files_load():
    from shared.params import CONFIG_DIR

    files = sorted((CONFIG_DIR / "zenoh").glob("*.toml"))
    assert files
    for path in files:
        load_bus_config(path)
