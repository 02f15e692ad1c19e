"""What the decoder fuzz tests (tests/test_fuzz_*.py) share: settings, nasty values, and
the mutations of a valid encoding."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

FMAX = 1.7976931348623157e308
F32MAX = float(np.finfo(np.float32).max)

# numpy's floating-point errors raised, so that a silent overflow or NaN fails a test; not
# underflow, whose result (zero or a subnormal number) is the right answer.
NUMPY_RAISE = {"over": "raise", "invalid": "raise", "divide": "raise", "under": "ignore"}

# No deadline (the machine is shared). The example database and derandomisation come from
# the profile tests/conftest.py loads: a failure found locally is replayed from
# .hypothesis/ on the next run, and under CI every run tries the same examples; either way
# a failure prints the blob that reproduces it (@reproduce_failure).
FUZZ = settings(deadline=None, max_examples=30, suppress_health_check=[HealthCheck.too_slow])

# Numbers that break arithmetic: NaN, infinities, huge and tiny finite values, -0.
nasty_floats = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, FMAX, 5e-324,
                                -0.0, 1e300, 3e38, F32MAX, 1e-45]) | st.floats()
ints = st.integers(-2**63, 2**64 - 1)  # what msgpack carries
# Any value msgpack can carry, nested a little.
any_value = st.recursive(
    st.none() | st.booleans() | ints | nasty_floats | st.text(max_size=20)
    | st.binary(max_size=80),
    lambda inner: st.lists(inner, max_size=4)
    | st.dictionaries(st.text(max_size=8) | ints, inner, max_size=4),
    max_leaves=8)


def unit_quaternions() -> st.SearchStrategy:
    return (st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)
            .filter(lambda q: math.hypot(*q) > 0.1)
            .map(lambda q: np.asarray(q) / math.hypot(*q)))


def float32_bytes(count: int) -> st.SearchStrategy:
    """`count` little-endian float32 with NaN, inf, the largest finite float32 and the like
    among them, or a wrong number of bytes."""
    values = st.lists(st.sampled_from([math.nan, math.inf, F32MAX, -F32MAX, 1e-45, 1.0, 0.0])
                      | st.floats(width=32), min_size=count, max_size=count)
    return (values.map(lambda v: np.array(v, "<f4").tobytes())
            | st.integers(0, count + 3).map(lambda n: np.ones(n, "<f4").tobytes())
            | st.binary(max_size=4 * count + 8))


@st.composite
def damaged(draw, payload: bytes) -> bytes:
    """`payload` cut short, or with a few bytes changed, inserted or deleted."""
    if draw(st.booleans()):
        return payload[:draw(st.integers(0, max(len(payload) - 1, 0)))]
    raw = bytearray(payload)
    for _ in range(draw(st.integers(1, 4))):
        at = draw(st.integers(0, max(len(raw) - 1, 0)))
        edit = draw(st.sampled_from(["set", "insert", "delete"]))
        if edit == "set" and raw:
            raw[at] = draw(st.integers(0, 255))
        elif edit == "insert":
            raw.insert(at, draw(st.integers(0, 255)))
        elif raw:
            del raw[at]
    return bytes(raw)


@st.composite
def mutated_map(draw, body: dict, fields: dict[str, st.SearchStrategy] | None = None
                ) -> tuple[dict, str | None]:
    """A copy of the decoded map `body` with one change: a field set to any value (or to
    one of `fields`' strategies for it: wrong array sizes, NaN ...), a field dropped, or
    one added. (the map, the field whose value changed, if one did)."""
    body = dict(body)
    kind = draw(st.sampled_from(["value", "value", "special", "drop", "extra"]))
    name = draw(st.sampled_from(sorted(body, key=str)))
    if kind == "special" and fields and name in fields:
        body[name] = draw(fields[name])
        return body, name
    if kind in ("value", "special"):
        body[name] = draw(any_value)
        return body, name
    if kind == "drop":
        del body[name]
        return body, None
    body[draw(st.text(max_size=8) | ints)] = draw(any_value)
    return body, None
