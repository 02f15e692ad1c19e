"""A message's fields: the spec of each (a finite number, a count, a flag, a string, a
float64 array, a pose), and the checks generated from a class's specs that every
construction (and, for the arrays, every decoding) runs (shared.messages.schema builds
the message classes on them).

Why generated: a message class's constructor and its array check are written out once
per class, one line per field, instead of a loop over the specs (JointState 3.7 -> 3.5 us,
ControlStatus 4.9 -> 4.0 us on the 2-core VM): the messages of a 1 kHz tick are built
several times a tick.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal

import msgspec
import numpy as np

_FMAX = sys.float_info.max  # msgspec's bounds for "finite": NaN and +-inf fall outside
_F8 = np.dtype("<f8")


class MessageError(ValueError):
    """A message failed validation; the text says which field and why."""


# --- field specs -------------------------------------------------------------------------


class _Spec:
    """A field's rules: `check` a value given to a constructor (returning it normalised),
    `check_wire` a decoded one (to word why msgspec refused it), and `wire_type`, the type
    msgspec decodes it as."""

    def check(self, name: str, v: Any) -> Any:
        raise NotImplementedError

    def check_wire(self, name: str, v: Any) -> Any:
        return self.check(name, v)

    def wire_type(self) -> Any:
        raise NotImplementedError


@dataclass(frozen=True)
class Scalar(_Spec):
    """A finite float, optionally bounded."""

    lo: float = -math.inf
    hi: float = math.inf

    def check(self, name: str, v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise MessageError(f"{name}: expected a number, got {type(v).__name__}")
        v = float(v)
        if not math.isfinite(v):
            raise MessageError(f"{name}: not finite ({v})")
        if not self.lo <= v <= self.hi:
            raise MessageError(f"{name}: {v} outside [{self.lo}, {self.hi}]")
        return v

    def wire_type(self) -> Any:
        return Annotated[float, msgspec.Meta(ge=max(self.lo, -_FMAX), le=min(self.hi, _FMAX))]


@dataclass(frozen=True)
class Count(_Spec):
    """A non-negative integer."""

    def check(self, name: str, v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise MessageError(f"{name}: expected a non-negative integer, got {v!r}")
        return int(v)

    def wire_type(self) -> Any:
        return Annotated[int, msgspec.Meta(ge=0)]


@dataclass(frozen=True)
class Flag(_Spec):
    def check(self, name: str, v: Any) -> bool:
        if not isinstance(v, bool):
            raise MessageError(f"{name}: expected true/false, got {v!r}")
        return v

    def wire_type(self) -> Any:
        return bool


@dataclass(frozen=True)
class Text(_Spec):
    max_len: int = 256
    choices: tuple[str, ...] = ()

    def check(self, name: str, v: Any) -> str:
        if not isinstance(v, str):
            raise MessageError(f"{name}: expected a string, got {type(v).__name__}")
        if len(v) > self.max_len:
            raise MessageError(f"{name}: longer than {self.max_len} characters")
        if self.choices and v not in self.choices:
            raise MessageError(f"{name}: {v!r} is not one of {list(self.choices)}")
        return str(v)

    def wire_type(self) -> Any:
        if self.choices:
            if max(map(len, self.choices)) > self.max_len:
                raise ValueError(f"a choice of {self.choices} is longer than {self.max_len}")
            return Literal[self.choices]
        return Annotated[str, msgspec.Meta(max_length=self.max_len)]


@dataclass(frozen=True)
class Array(_Spec):
    """A float64 array of shape `shape`; a leading -1 means 0..max_rows rows.

    On the wire: its raw little-endian float64 bytes, in C order. In a message: a
    read-only numpy array over such bytes (decoded, or copied from the constructor's value).
    """

    shape: tuple[int, ...]
    max_rows: int = 64

    def __post_init__(self) -> None:
        object.__setattr__(self, "_row", int(np.prod(self.shape[1:])) if len(self.shape) > 1
                           else 1)
        object.__setattr__(self, "_size", int(np.prod(self.shape)))

    def raw(self, name: str, v: Any) -> tuple[bytes, tuple[int, ...]]:
        """The value's float64 bytes and shape, once its size is right (the message checks
        finiteness, of all its arrays at once)."""
        if type(v) is bytes or isinstance(v, bytes | bytearray | memoryview):
            raw = v if type(v) is bytes else bytes(v)
            return raw, self._shape_of(name, len(raw))
        try:
            a = np.asarray(v, dtype=_F8)
        except (TypeError, ValueError):
            raise MessageError(f"{name}: not a numeric array") from None
        if a.ndim == 1 and len(self.shape) == 2 and self.shape[0] == -1 and a.size == 0:
            a = a.reshape(0, self.shape[1])
        want = self.shape
        if want[0] == -1:
            ok = a.shape[1:] == want[1:] and a.shape[0] <= self.max_rows
        else:
            ok = a.shape == want
        if not ok:
            raise MessageError(f"{name}: shape {a.shape}, expected {_shape_text(want)}")
        return a.tobytes(), a.shape

    def _shape_of(self, name: str, nbytes: int) -> tuple[int, ...]:
        if nbytes % 8:
            raise MessageError(f"{name}: {nbytes} bytes is not a whole number of float64")
        n = nbytes // 8
        if self.shape[0] == -1:
            if n % self._row or n // self._row > self.max_rows:
                raise MessageError(f"{name}: {n} values do not fill at most {self.max_rows} "
                                   f"rows of {self._row}")
            return (n // self._row, *self.shape[1:])
        if n != self._size:
            raise MessageError(f"{name}: {n} values, expected {_shape_text(self.shape)}")
        return self.shape

    finish: ClassVar[Any] = None  # optional check(name, array) after finiteness

    def check(self, name: str, v: Any) -> np.ndarray:
        raw, shape = self.raw(name, v)
        a = _finite(name, np.frombuffer(raw, _F8).reshape(shape))
        if self.finish is not None:
            self.finish(name, a)
        return a

    def check_wire(self, name: str, v: Any) -> Any:
        if not isinstance(v, bytes | bytearray):
            raise MessageError(f"{name}: expected float64 bytes, got {type(v).__name__}")
        return self.check(name, v)

    def wire_type(self) -> Any:
        return bytes


@dataclass(frozen=True)
class Pose(Array):
    """A pose (px, py, pz, qx, qy, qz, qw) whose quaternion has unit norm (within 1%)."""

    shape: tuple[int, ...] = (7,)

    def finish(self, name: str, a: np.ndarray) -> None:
        n = math.hypot(*a[3:].tolist())  # no overflow (nor warning) for huge values
        if abs(n - 1.0) > 0.01:
            raise MessageError(f"{name}: quaternion norm {n:.4g}, expected 1")


def _finite(name: str, a: np.ndarray) -> np.ndarray:
    if not np.isfinite(a).all():
        raise MessageError(f"{name}: contains non-finite values")
    return a


def _shape_text(shape: tuple[int, ...]) -> str:
    return "(" + ", ".join("n" if s == -1 else str(s) for s in shape) + ")"


def _vec(n: int) -> Array:
    return Array((n,))


STAMP = Scalar(0.0)
POSE = Pose()


# --- the checks generated per class ----------------------------------------------------


def array_check(name: str, schema: dict[str, Any]) -> Any:
    """The __post_init__ of a message class with arrays, generated from its specs: both
    decoding and construction make each array a read-only float64 array over its own
    bytes (a decoded field's bytes as they are, a given array copied: the message owns
    its values), then check that every value is finite, then each array's own finish."""
    env: dict[str, Any] = {"_nd": np.ndarray, "_F8": _F8, "_set": msgspec.structs.force_setattr,
                           "_isfinite": math.isfinite, "_mv": memoryview, "_finite": _finite}
    body, raws, names = [], [], []
    for i, (field, spec) in enumerate((f, s) for f, s in schema.items()
                                      if isinstance(s, Array)):
        env[f"_s{i}"], env[f"_sh{i}"] = spec, spec.shape
        names.append(field)
        raws.append(f"r{i}")
        if spec.shape[0] == -1:  # rows vary: the spec measures it
            body.append(f"    r{i}, sh{i} = _s{i}.raw('{field}', self.{field})")
        else:
            body.append(f"""    v = self.{field}
    if type(v) is bytes and len(v) == {8 * spec._size}:
        r{i}, sh{i} = v, _sh{i}
    elif type(v) is _nd and v.dtype is _F8 and v.shape == _sh{i}:
        r{i}, sh{i} = v.tobytes(), _sh{i}
    else:
        r{i}, sh{i} = _s{i}.raw('{field}', v)""")
        body.append(f"    _set(self, '{field}', _nd(sh{i}, _F8, r{i}))")
    # Finiteness of every value at once: a NaN or an inf makes their sum non-finite. (So,
    # rarely, does an overflow; the exact check then finds nothing.) A Python sum over
    # the bytes is cheaper than any numpy reduction at these sizes, and silent.
    body.append(f"    if not _isfinite(sum(_mv({' + '.join(raws)}).cast('d'))):")
    body += [f"        _finite('{field}', self.{field})" for field in names]
    for i, field in enumerate(names):
        if env[f"_s{i}"].finish is not None:
            body.append(f"    _s{i}.finish('{field}', self.{field})")
    source = "def __post_init__(self):\n" + "\n".join(body) + "\n"
    exec(compile(source, f"<{name} arrays>", "exec"), env)
    return env["__post_init__"]


_MISSING = object()


def constructor(cls: type) -> Any:
    """The checked constructor of a message class, generated from its specs.

    A function with one parameter per field (its default, if the field has one), whose
    body checks each non-array field in the field's own line: a well-typed value passes
    at once, anything else goes to its spec, which words the refusal (or converts, as an
    int given for a float). Cheaper than a loop over the specs (Alpha, which has no
    array: 1.5 -> 1.0 us), and the messages of a 1 kHz tick are built several a tick.
    """
    name, specs = cls.__name__, cls.SCHEMA
    # Builtins by private names: a field may be called `type` (its parameter shadows it).
    env: dict[str, Any] = {"_new": msgspec.StructMeta.__call__, "_cls": cls,
                           "_MISSING": _MISSING, "_type": type, "_float": float, "_int": int}
    params, body = [], []
    for i, (field, spec) in enumerate(specs.items()):
        env[f"_s{i}"] = spec
        if field in cls._DEFAULTS:
            env[f"_d{i}"] = cls._DEFAULTS[field]
            params.append(f"{field}=_d{i}")
        else:
            params.append(f"{field}=_MISSING")
            body.append(f"    if {field} is _MISSING:\n"
                        f"        raise TypeError(\"{name}() missing required argument "
                        f"'{field}'\")")
        kind = type(spec)
        if kind is Scalar:
            env[f"_lo{i}"], env[f"_hi{i}"] = max(spec.lo, -_FMAX), min(spec.hi, _FMAX)
            # NaN fails both comparisons
            body.append(f"    if _type({field}) is not _float or not _lo{i} <= {field} <= _hi{i}:"
                        f"\n        {field} = _s{i}.check('{field}', {field})")
        elif kind is Count:
            body.append(f"    if _type({field}) is not _int or {field} < 0:\n"
                        f"        {field} = _s{i}.check('{field}', {field})")
        elif kind is Flag:
            body.append(f"    if {field} is not True and {field} is not False:\n"
                        f"        _s{i}.check('{field}', {field})")
        elif not isinstance(spec, Array):
            body.append(f"    {field} = _s{i}.check('{field}', {field})")
    fields = ", ".join(specs)
    body.append(f"    return _new(_cls, '{name}', {cls.VERSION}, {fields})")
    source = f"def {name}({', '.join(params)}):\n" + "\n".join(body) + "\n"
    exec(compile(source, f"<{name} builder>", "exec"), env)
    return env[name]
