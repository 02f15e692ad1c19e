"""Wire messages and parameter files: round trips, and strict rejection with reasons."""

from __future__ import annotations

import math
import pickle

import msgpack
import numpy as np
import pytest

from shared import messages as m
from shared.bus import load_bus_config
from shared.params import ConfigError, load_profile, parse_override
from shared.topics import MESSAGE_TYPES, Topics


def joint_state(**changes) -> m.JointState:
    fields = dict(stamp=1.25, seq=7, q=np.arange(7) * 0.1, dq=np.zeros(7), tau=np.ones(7),
                  tau_ext=np.zeros(7), gripper_width=0.08, robot_adds_gravity=False, holding=False)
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
        (lambda b: b.pop("_t"), "message type is None"),
        (lambda b: b.pop("_v"), "schema version None"),
        (lambda b: b.update(dq=np.full(7, -np.inf).tobytes()), "dq: contains non-finite"),
        (lambda b: b.update(q=[0.0] * 7), "q: expected float64 bytes, got list"),
        (lambda b: b.update(stamp=float("nan")), "stamp: not finite"),
        (lambda b: b.update(stamp=True), "stamp: expected a number, got bool"),
        (lambda b: b.update(seq=7.0), "seq: expected a non-negative integer"),
        (lambda b: b.update(holding=1), "holding: expected true/false"),
        (lambda b: b.update(gripper_width=0.5), "gripper_width: 0.5 outside"),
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
        (b"\x91" * 5000 + b"\xc0", "not msgpack"),  # nested too deep
        (b"\x81\xa1q" + b"\x91" * 5000 + b"\xc0", "not msgpack"),
        (msgpack.packb({**body_of(joint_state()), 1: 2}), "unknown field 1"),
    ],
)
def test_garbage_payloads_are_rejected(payload, reason):
    with pytest.raises(m.MessageError, match=reason):
        m.JointState.decode(payload)


def test_a_wrong_shape_or_a_bad_value_is_refused_at_construction():
    with pytest.raises(m.MessageError, match=r"q: shape \(6,\), expected \(7\)"):
        joint_state(q=np.zeros(6))
    with pytest.raises(m.MessageError, match="q: not a numeric array"):
        joint_state(q=["a"] * 7)
    with pytest.raises(m.MessageError, match="stamp: not finite"):
        joint_state(stamp=math.inf)
    with pytest.raises(m.MessageError, match="seq: expected a non-negative integer"):
        joint_state(seq=np.int64(3))
    with pytest.raises(m.MessageError, match="holding: expected true/false"):
        joint_state(holding=np.bool_(False))
    with pytest.raises(TypeError, match="missing required argument 'holding'"):
        m.JointState(stamp=0.0, seq=0, q=np.zeros(7), dq=np.zeros(7), tau=np.zeros(7),
                     tau_ext=np.zeros(7), gripper_width=0.0, robot_adds_gravity=False)
    with pytest.raises(TypeError, match="extra"):
        joint_state(extra=1)


def test_a_message_keeps_read_only_float64_copies_of_its_arrays():
    q = np.arange(7.0)
    msg = joint_state(q=q, dq=[0, 1, 2, 3, 4, 5, 6], stamp=2, gripper_width=np.float64(0.04))
    q[0] = 99.0
    assert msg.q[0] == 0.0 and msg.q.dtype == np.float64 and msg.q.shape == (7,)
    assert msg.dq.dtype == np.float64 and msg.dq @ np.ones(7) == 21.0
    assert type(msg.stamp) is float and type(msg.gripper_width) is float
    assert not msg.q.flags.writeable
    assert not m.JointState.decode(msg.encode()).q.flags.writeable


def test_replace_checks_the_changed_fields_and_keeps_the_others():
    msg = joint_state()
    later = msg.replace(seq=8, q=np.ones(7))
    assert later.seq == 8 and np.array_equal(later.q, np.ones(7))
    assert np.array_equal(later.tau, msg.tau) and later.stamp == msg.stamp
    with pytest.raises(m.MessageError, match="q: contains non-finite"):
        msg.replace(q=np.full(7, np.nan))
    with pytest.raises(m.MessageError, match="seq"):
        msg.replace(seq=-2)


def test_restamped_checks_the_stamp_and_shares_the_read_only_arrays():
    msg = joint_state()
    later = msg.restamped(2.5)
    assert later.stamp == 2.5 and msg.stamp != 2.5 and later.seq == msg.seq
    assert later.q is msg.q and not later.q.flags.writeable
    assert m.JointState.decode(later.encode()).stamp == 2.5
    with pytest.raises(m.MessageError, match="stamp"):
        msg.restamped(float("nan"))


def test_huge_but_finite_values_pass_the_finiteness_check():
    # The fast check sums every value: an overflow there must not refuse finite values.
    msg = joint_state(q=np.full(7, 1e308), dq=np.full(7, 1e308))
    assert m.JointState.decode(msg.encode()).q[0] == 1e308


def _sample(cls: type[m.Message]) -> m.Message:
    """A valid message of any type, built from its SCHEMA."""
    values = {}
    for name, spec in cls.SCHEMA.items():
        if isinstance(spec, m.Pose):
            values[name] = np.array([0.1, 0.2, 0.3, 0.0, 0.0, 0.6, 0.8])
        elif isinstance(spec, m.HandJoints):  # all 26, each flagged tracked or not
            values[name] = np.column_stack([np.arange(78.0).reshape(26, 3) / 7,
                                            np.arange(26) % 2])
        elif isinstance(spec, m.Array):
            shape = (2, *spec.shape[1:]) if spec.shape[0] == -1 else spec.shape
            values[name] = np.arange(int(np.prod(shape)), dtype=float).reshape(shape) / 7
        elif isinstance(spec, m.Scalar):
            values[name] = min(max(0.0625, spec.lo), spec.hi)
        elif isinstance(spec, m.Count):
            values[name] = 3
        elif isinstance(spec, m.Flag):
            values[name] = True
        elif isinstance(spec, m.Text):
            values[name] = spec.choices[-1] if spec.choices else "some text"
        elif isinstance(spec, m.Counters):
            values[name] = {"received.JointState": 5, "rejected.Alpha": 0}
        else:
            raise AssertionError(f"{cls.__name__}.{name}: no sample for {spec!r}")
    return cls(**values)


ALL_TYPES = sorted((t for t in vars(m).values()
                    if isinstance(t, type) and issubclass(t, m.Message) and t is not m.Message),
                   key=lambda t: t.__name__)


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda t: t.__name__)
def test_every_message_type_round_trips_on_the_unchanged_wire_layout(cls):
    msg = _sample(cls)
    payload = msg.encode()
    body = msgpack.unpackb(payload)
    # The layout every peer and tool knows: {"_t", "_v", fields in order}, arrays as raw
    # little-endian float64 bytes, exactly as plain msgpack writes that map.
    assert list(body) == ["_t", "_v", *cls.SCHEMA]
    assert body["_t"] == cls.__name__ and body["_v"] == cls.VERSION
    assert msgpack.packb(body, use_bin_type=True) == payload
    back = cls.decode(payload)
    assert type(back) is cls and back.encode() == payload
    for name, spec in cls.SCHEMA.items():
        if isinstance(spec, m.Array):
            assert body[name] == np.asarray(getattr(msg, name), "<f8").tobytes()
            assert getattr(back, name).dtype == np.float64
            assert np.array_equal(getattr(back, name), getattr(msg, name))
        else:
            assert getattr(back, name) == getattr(msg, name)
    # Any key order decodes (another encoder may not keep ours).
    reordered = dict(reversed(list(body.items())))
    assert cls.decode(msgpack.packb(reordered, use_bin_type=True)).encode() == payload


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda t: t.__name__)
def test_every_message_type_refuses_a_missing_or_extra_field(cls):
    body = msgpack.unpackb(_sample(cls).encode())
    last = list(cls.SCHEMA)[-1]  # a field with a default is still required on the wire
    with pytest.raises(m.MessageError, match=f"missing field {last}"):
        cls.decode(msgpack.packb({k: v for k, v in body.items() if k != last}))
    with pytest.raises(m.MessageError, match="unknown field zz"):
        cls.decode(msgpack.packb({**body, "zz": 0}))


def test_control_status_round_trips_and_is_checked():
    status = m.ControlStatus(stamp=0.5, seq=3, pair_distances=[0.1, 0.2, 0.3],
                             gripper_points=np.eye(3), target_points=np.ones((3, 3)),
                             tracking=True, has_target=True, alpha=0.05,
                             joint_limit_torque=1.5, tau_ext=np.arange(7.0), clipped=False,
                             compute_us=80.0)
    back = m.ControlStatus.decode(status.encode())
    assert np.array_equal(back.gripper_points, np.eye(3)) and back.joint_limit_torque == 1.5
    assert np.array_equal(back.tau_ext, np.arange(7.0))
    assert back.pair_distances.shape == (3,) and back.tracking and not back.clipped
    with pytest.raises(m.MessageError, match="alpha"):
        status.replace(alpha=0.6)
    with pytest.raises(m.MessageError, match="joint_limit_torque"):
        status.replace(joint_limit_torque=-1.0)
    with pytest.raises(m.MessageError, match=r"target_points: shape \(3,\)"):
        status.replace(target_points=np.zeros(3))
    body = msgpack.unpackb(status.encode())
    body["gripper_points"] = body["gripper_points"][:-8]
    with pytest.raises(m.MessageError, match="gripper_points: 8 values"):
        m.ControlStatus.decode(msgpack.packb(body))


def test_messages_pickle_through_the_checked_constructor():
    msg = joint_state()
    back = pickle.loads(pickle.dumps(msg))
    assert back.seq == msg.seq and np.array_equal(back.q, msg.q)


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


@pytest.mark.parametrize("rows, words", [
    (np.ones((25, 4)), "25 joints, expected 0 or 26"),
    (np.full((26, 4), 0.5), "neither 0 nor 1"),
    (np.ones((26, 3)), "shape"),
])
def test_a_hand_target_carries_no_joints_or_all_26_each_flagged(rows, words):
    """A skeleton cut short or with a tracked flag that is no flag is refused, naming
    the field; none and 26 are targets."""
    pose = [0.5, 0, 0.3, 0, 0, 0, 1.0]
    fields = dict(stamp=0.5, grasp_pose=pose, twist=np.zeros(6), palm_pose=pose,
                  tracking=True)
    assert m.HandTarget(**fields).hand_joints.shape == (0, 4)
    whole = m.HandTarget(**fields, hand_joints=np.ones((26, 4)))
    assert m.HandTarget.decode(whole.encode()).hand_joints.shape == (26, 4)
    with pytest.raises(m.MessageError, match=f"hand_joints: .*{words}"):
        m.HandTarget(**fields, hand_joints=rows)
    body = msgpack.unpackb(whole.encode())
    body["hand_joints"] = np.asarray(rows, dtype="<f8").tobytes()
    with pytest.raises(m.MessageError, match="hand_joints"):
        m.HandTarget.decode(msgpack.packb(body))


def test_a_message_whose_fields_are_named_like_builtins_is_built_and_checked():
    """Each class's constructor is generated with a parameter per field: a field called
    `type` or `int` must not change how the others are checked."""
    from typing import ClassVar

    class Named(m.Message):
        type: float
        int: int
        SCHEMA: ClassVar = {"type": m.Scalar(0.0, 1.0), "int": m.Count()}

    msg = Named(type=0.5, int=3)
    assert (msg.type, msg.int) == (0.5, 3)
    assert Named.decode(msg.encode()).int == 3
    with pytest.raises(m.MessageError, match="type: 2.0 outside"):
        Named(type=2.0, int=3)
    with pytest.raises(m.MessageError, match="int: expected a non-negative integer"):
        Named(type=0.5, int=-1)
