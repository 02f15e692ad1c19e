"""Golden wire bytes: every message type's payload at its current version, committed.

Peers of another release, tools and recordings read these bytes; the code must go on
writing and reading them exactly. A field reordered, renamed, added or retyped without a
version bump changes the payload and fails here; a bump needs its new fixture, which
`python -m tests.test_wire_fixtures` writes (it never overwrites one: a version's bytes
are fixed once released). The code decodes only the current version of each type, so an
older version's payload must be refused, with a reason that names the version.
"""

from __future__ import annotations

import sys
from pathlib import Path

import msgpack
import pytest

from shared import messages as m
from tests.test_messages import ALL_TYPES, _sample

FIXTURES = Path(__file__).parent / "wire"


def fixture_path(cls: type[m.Message], version: int | None = None) -> Path:
    return FIXTURES / f"{cls.__name__}.v{cls.VERSION if version is None else version}.msgpack"


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda t: t.__name__)
def test_the_current_version_writes_and_reads_its_committed_bytes(cls):
    path = fixture_path(cls)
    assert path.exists(), (f"{path.name} is missing: a new message type or version needs "
                           f"its golden bytes (python -m tests.test_wire_fixtures)")
    golden = path.read_bytes()
    changed = (f"{cls.__name__} v{cls.VERSION} is no longer the layout released: a "
               f"changed field needs a version bump (and its fixture)")
    try:
        back = cls.decode(golden)
    except m.MessageError as exc:
        raise AssertionError(f"{changed}; decoding its bytes: {exc}") from None
    assert back.encode() == golden, changed  # the same fields, in the same order


@pytest.mark.parametrize("cls", [t for t in ALL_TYPES if t.VERSION > 1],
                         ids=lambda t: t.__name__)
def test_an_older_version_is_refused_with_the_version_named(cls):
    body = msgpack.unpackb(fixture_path(cls).read_bytes())
    body["_v"] = cls.VERSION - 1
    with pytest.raises(m.MessageError, match=r"_v|version"):
        cls.decode(msgpack.packb(body, use_bin_type=True))


def test_every_fixture_is_of_a_known_type_and_version():
    known = {fixture_path(cls).name for cls in ALL_TYPES}
    stray = sorted(p.name for p in FIXTURES.glob("*.msgpack") if p.name not in known)
    # An old version's fixture may stay, but then the test above must cover its refusal.
    for name in stray:
        type_name, version = name.split(".")[0], int(name.split(".")[1][1:])
        cls = getattr(m, type_name, None)
        assert cls is not None and version < cls.VERSION, f"{name}: no such type or version"
        with pytest.raises(m.MessageError):
            cls.decode((FIXTURES / name).read_bytes())


def write_missing() -> int:
    FIXTURES.mkdir(exist_ok=True)
    written = 0
    for cls in ALL_TYPES:
        path = fixture_path(cls)
        if not path.exists():
            path.write_bytes(_sample(cls).encode())
            print(f"wrote {path}")
            written += 1
    return written


if __name__ == "__main__":
    sys.exit(0 if write_missing() >= 0 else 1)
