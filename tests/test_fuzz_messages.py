"""Fuzzing every Zenoh message type: `decode` returns a valid message or a MessageError.

Random bytes, and valid encodings of each type (built from its SCHEMA) with one field
changed to a wrong type, NaN, inf, a huge finite value or a wrong array size, a field
taken out or one added, the tags changed, or the bytes cut short or flipped. A message
that decodes must be one its peers could have built: constructing it again from its own
fields gives the same bytes. A refusal of a changed field names that field.
"""

from __future__ import annotations

import functools
import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared import messages as m
from tests.fuzzing import FMAX, FUZZ, NUMPY_RAISE, any_value, ints, nasty_floats, unit_quaternions

ALL_TYPES = sorted((t for t in vars(m).values()
                    if isinstance(t, type) and issubclass(t, m.Message) and t is not m.Message),
                   key=lambda t: t.__name__)


def arrays(rows: st.SearchStrategy, shape: tuple[int, ...]) -> st.SearchStrategy:
    """float64 arrays of `rows` rows of shape[1:], finite, of any scale (huge values
    included), with a few values of hypothesis' choosing (cheaper than drawing them all)."""
    row = int(np.prod(shape[1:]))

    def build(n: int, seed: int, scale: float, values: list) -> np.ndarray:
        a = np.random.default_rng(seed).uniform(-1.0, 1.0, n * row) * scale
        for i, v in values:
            if a.size:
                a[i % a.size] = v
        return a.reshape((n, *shape[1:]))
    return st.builds(build, rows, st.integers(0, 2**32 - 1),
                     st.sampled_from([1.0, 10.0, 1e-300, 1e300, FMAX]),
                     st.lists(st.tuples(st.integers(0, 2**16), st.floats(-FMAX, FMAX)),
                              max_size=3))


def valid_value(spec) -> st.SearchStrategy:
    """A value `spec` accepts, anywhere in its range (huge finite values included)."""
    if isinstance(spec, m.Pose):
        return st.tuples(arrays(st.just(3), (3,)), unit_quaternions()).map(
            lambda pq: np.concatenate([pq[0], pq[1]]))
    if isinstance(spec, m.HandJoints):  # none, or all 26 with 0/1 tracked flags
        return st.one_of(st.just(np.zeros((0, 4))), st.tuples(
            arrays(st.just(26), (26, 3)),
            st.lists(st.sampled_from([0.0, 1.0]), min_size=26, max_size=26)).map(
            lambda xf: np.column_stack([xf[0], xf[1]])))
    if isinstance(spec, m.Array):
        rows = st.integers(0, spec.max_rows) if spec.shape[0] == -1 else st.just(spec.shape[0])
        return arrays(rows, spec.shape)
    if isinstance(spec, m.Scalar):
        return st.floats(max(spec.lo, -FMAX), min(spec.hi, FMAX))
    if isinstance(spec, m.Count):
        return st.integers(0, 2**64 - 1)
    if isinstance(spec, m.Flag):
        return st.booleans()
    if isinstance(spec, m.Text):
        if spec.choices:
            return st.sampled_from(spec.choices)
        return st.text(max_size=12) | st.just("x" * spec.max_len)
    if isinstance(spec, getattr(m, "Counters", ())):
        return st.dictionaries(st.text(max_size=64), st.integers(0, 2**64 - 1), max_size=8)
    # Any other kind of field: plausible values it accepts.
    candidates = (st.dictionaries(st.text(max_size=64), st.integers(0, 2**63 - 1), max_size=8)
                  | st.text(max_size=64) | st.integers(0, 2**32))

    def accepted(v) -> bool:
        try:
            spec.check("field", v)
        except m.MessageError:
            return False
        return True
    return candidates.filter(accepted)


@functools.cache
def messages(cls: type[m.Message]) -> st.SearchStrategy:
    return st.fixed_dictionaries({name: valid_value(spec) for name, spec in cls.SCHEMA.items()}
                                 ).map(lambda fields: cls(**fields))


def assert_valid(msg: m.Message, cls: type[m.Message]) -> None:
    """A decoded message is what its type promises: checked arrays of the documented
    shapes, finite values, and fields its peers' constructors accept."""
    assert type(msg) is cls
    for name, spec in cls.SCHEMA.items():
        v = getattr(msg, name)
        if isinstance(spec, m.Array):
            assert v.dtype == np.float64 and np.isfinite(v).all()
            if spec.shape[0] == -1:
                assert v.shape[1:] == spec.shape[1:] and v.shape[0] <= spec.max_rows
            else:
                assert v.shape == spec.shape
        elif isinstance(spec, m.Scalar):
            assert type(v) is float and math.isfinite(v) and spec.lo <= v <= spec.hi
    again = cls(**{name: getattr(msg, name) for name in cls.SCHEMA})
    assert again.encode() == msg.encode()


def decode_or_refuse(cls: type[m.Message], payload: bytes) -> m.Message | m.MessageError:
    with np.errstate(**NUMPY_RAISE):  # a silent overflow is a bug too
        try:
            msg = cls.decode(payload)
        except m.MessageError as exc:
            assert str(exc)
            return exc
    assert_valid(msg, cls)
    return msg


@settings(FUZZ, max_examples=300)
@given(cls=st.sampled_from(ALL_TYPES), data=st.binary(max_size=600))
def test_random_bytes_decode_or_raise_a_message_error(cls, data):
    decode_or_refuse(cls, data)


@functools.cache
def wrong_array(spec: m.Array) -> st.SearchStrategy:
    """Bytes for an array field: the wrong size, or the right size with NaN, inf or huge
    values in it, or too many rows."""
    n = spec._size if spec.shape[0] != -1 else spec._row * (spec.max_rows + 1)
    values = st.lists(nasty_floats, min_size=n, max_size=n)
    return (st.binary(max_size=8 * n + 16)
            | values.map(lambda v: np.array(v, "<f8").tobytes())
            | st.integers(0, n + 8).map(lambda k: np.ones(k, "<f8").tobytes()))


@st.composite
def mutated(draw, cls: type[m.Message]) -> tuple[bytes, bytes | None, str | None]:
    """A valid encoding of `cls`, maybe changed: (payload, the valid encoding if it was
    left unchanged, the field changed if one was)."""
    valid = draw(messages(cls)).encode()
    body = msgpack.unpackb(valid)
    name = draw(st.sampled_from(list(cls.SCHEMA)))
    spec = cls.SCHEMA[name]
    kind = draw(st.sampled_from(["none", "value", "value", "array", "drop", "extra", "tags",
                                 "truncate", "flip"]))
    changed = None
    if kind == "value":
        body[name], changed = draw(any_value), name
    elif kind == "array":
        if not isinstance(spec, m.Array):
            return valid, valid, None
        body[name], changed = draw(wrong_array(spec)), name
    elif kind == "drop":
        del body[draw(st.sampled_from(list(body)))]
    elif kind == "extra":
        body[draw(st.text(max_size=8) | ints)] = draw(any_value)
    elif kind == "tags":
        body[draw(st.sampled_from(["_t", "_v"]))] = draw(
            st.sampled_from([t.__name__ for t in ALL_TYPES]) | any_value)
    payload = msgpack.packb(body, use_bin_type=True)
    if kind == "truncate":
        payload = payload[:draw(st.integers(0, len(payload) - 1))]
    elif kind == "flip":
        raw = bytearray(payload)
        for _ in range(draw(st.integers(1, 4))):
            raw[draw(st.integers(0, len(raw) - 1))] = draw(st.integers(0, 255))
        payload = bytes(raw)
    return payload, valid if kind == "none" else None, changed


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda t: t.__name__)
@FUZZ
@given(data=st.data())
def test_mutated_messages_decode_or_raise_a_message_error_naming_the_field(cls, data):
    payload, unchanged, changed = data.draw(mutated(cls))
    out = decode_or_refuse(cls, payload)
    if unchanged is not None:
        assert isinstance(out, cls) and out.encode() == unchanged
    if isinstance(out, m.MessageError) and changed is not None:
        assert changed in str(out), (changed, str(out))
