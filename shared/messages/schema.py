"""The schema engine every message is built on: the Message base, and encoding, decoding
and validation, over the field specs of shared.messages.fields (shared.messages has the
rules every message keeps).

How: each message class is a frozen msgspec.Struct built from its SCHEMA, one spec per
field. Decoding is msgspec's (one cached msgspec.msgpack.Decoder per type): in C it checks
the type and version tags, that every field is there and no other, and each number's type
and bounds (NaN and inf fall outside every bound); then the arrays' sizes and finiteness
are checked, all arrays at once, and they become read-only float64 numpy arrays over
their bytes. Construction checks the numbers, flags and strings with the specs in Python
(a constructor generated per class from its specs, which decoding does not go through)
and the arrays the same way as decoding (a `__post_init__` generated per class, which both
run); a constructed message keeps copies of the arrays it was given. When msgspec refuses
a payload, the specs word the reason.
"""

from __future__ import annotations

import copy
from typing import Any, ClassVar, Literal, TypeVar

import msgspec
import numpy as np

from shared.messages.fields import _F8, Array, MessageError, array_check, constructor

MAX_MESSAGE_BYTES = 16 * 1024  # the largest message (a hand skeleton) is about 2 KiB


# --- the message base --------------------------------------------------------------------


class _MessageMeta(msgspec.StructMeta):
    """Turns a class with a SCHEMA into the msgspec.Struct of its wire form, and checks
    every construction.

    The struct's fields are "_t" (Literal type name) and "_v" (Literal version), then the
    SCHEMA's fields with the wire types of their specs, all required on the wire: field
    defaults apply to construction only. The class body annotates the same fields, in the
    same order, with the types a reader sees (np.ndarray for an array).
    """

    def __new__(mcls, name: str, bases: tuple, ns: dict[str, Any], **config: Any):
        schema = ns.get("SCHEMA")
        if schema is None:
            if any(getattr(b, "_FIELDS", ()) for b in bases):
                raise TypeError(f"{name}: a message subclass needs its own SCHEMA")
            return super().__new__(mcls, name, bases, ns, **config)
        declared = [n for n, t in ns.get("__annotations__", {}).items()
                    if not str(t).startswith(("ClassVar", "typing.ClassVar"))]
        if declared != list(schema):
            raise TypeError(f"{name}: fields {declared} differ from its SCHEMA {list(schema)}")
        version = ns.get("VERSION", next((b.VERSION for b in bases if hasattr(b, "VERSION")), 1))
        defaults = {n: ns.pop(n) for n in schema if n in ns}
        ns["__annotations__"] = {"_t": Literal[name], "_v": Literal[version],
                                 **{n: spec.wire_type() for n, spec in schema.items()}}
        if any(isinstance(spec, Array) for spec in schema.values()):
            ns["__post_init__"] = array_check(name, schema)
        cls = super().__new__(mcls, name, bases, ns, **config)
        cls._FIELDS = tuple(schema)
        cls._DEFAULTS = defaults
        cls._DECODER = msgspec.msgpack.Decoder(cls)
        cls._BUILD = constructor(cls)
        return cls

    def __call__(cls, *args: Any, **kwargs: Any) -> Any:
        # Construction (decoding does not come here): the non-array fields are checked by
        # the class's own generated builder, the arrays in __post_init__.
        return cls._BUILD(*args, **kwargs)


class Message(msgspec.Struct, metaclass=_MessageMeta, frozen=True, eq=False,
              forbid_unknown_fields=True):
    """Base of every wire message: a frozen msgspec.Struct with a SCHEMA of field specs.

    Build one with keyword arguments (`JointState(stamp=..., q=...)`); `msg.encode()` is
    its payload, `JointState.decode(payload)` the message back, `msg.replace(q=...)` a
    checked copy with some fields changed.
    """

    SCHEMA: ClassVar[dict[str, Any]]
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = MAX_MESSAGE_BYTES  # decode refuses a larger payload
    _FIELDS: ClassVar[tuple[str, ...]] = ()
    _DEFAULTS: ClassVar[dict[str, Any]] = {}
    _DECODER: ClassVar[msgspec.msgpack.Decoder]
    _BUILD: ClassVar[Any]

    def encode(self) -> bytes:
        return _ENCODER.encode(self)

    @classmethod
    def decode(cls: type[_M], data: bytes) -> _M:
        if not isinstance(data, bytes | bytearray | memoryview):
            raise MessageError(f"{cls.__name__}: payload is {type(data).__name__}, not bytes")
        size = data.nbytes if isinstance(data, memoryview) else len(data)
        if size > cls.MAX_BYTES:
            raise MessageError(f"{cls.__name__}: {size} bytes exceeds the {cls.MAX_BYTES} "
                               f"bytes a {cls.__name__} may take")
        try:
            return cls._DECODER.decode(data)
        except msgspec.ValidationError as exc:
            raise _refusal(cls, data, exc) from None
        except (msgspec.DecodeError, RecursionError) as exc:  # RecursionError: nested deep
            raise MessageError(f"{cls.__name__}: not msgpack ({exc})") from None

    def replace(self: _M, **changes: Any) -> _M:
        fields = {name: getattr(self, name) for name in self._FIELDS}
        fields.update(changes)
        return type(self)(**fields)

    def restamped(self: _M, stamp: float) -> _M:
        """The same message stamped `stamp` (checked), its read-only arrays shared: for a
        producer that answers every tick with an unchanged value (no copy, no re-check)."""
        spec = self.SCHEMA.get("stamp")
        if spec is None:
            raise TypeError(f"{type(self).__name__} has no stamp")
        out = copy.copy(self)  # a struct's copy: the fields as they are, no __post_init__
        msgspec.structs.force_setattr(out, "stamp", spec.check("stamp", stamp))
        return out

    def __repr__(self) -> str:
        fields = ", ".join(f"{name}={getattr(self, name)!r}" for name in self._FIELDS)
        return f"{type(self).__name__}({fields})"

    def __reduce__(self) -> tuple:  # pickle and copy through the checked constructor
        return _rebuild, (type(self), {name: getattr(self, name) for name in self._FIELDS})


_M = TypeVar("_M", bound=Message)


def _rebuild(cls: type[_M], fields: dict[str, Any]) -> _M:
    return cls(**fields)


def _enc_hook(obj: Any) -> Any:
    # A message's arrays are read-only views of their own float64 bytes: send those.
    if type(obj) is np.ndarray:
        base = obj.base
        if type(base) is bytes and len(base) == obj.nbytes:
            return base
        return np.ascontiguousarray(obj, _F8).tobytes()
    raise NotImplementedError(f"cannot encode a {type(obj).__name__}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)


def _refusal(cls: type[Message], data: Any, exc: msgspec.ValidationError) -> MessageError:
    """Why msgspec refused `data` as a `cls`, in the specs' words."""
    if isinstance(exc.__cause__, MessageError):  # raised by __post_init__: an array
        return exc.__cause__
    try:
        body = msgspec.msgpack.decode(data)
    except (msgspec.DecodeError, RecursionError) as err:
        return MessageError(f"{cls.__name__}: not msgpack ({err})")
    if not isinstance(body, dict):
        return MessageError(f"{cls.__name__}: expected a map, got {type(body).__name__}")
    kind, version = body.pop("_t", None), body.pop("_v", None)
    if kind != cls.__name__:
        return MessageError(f"{cls.__name__}: message type is {kind!r}")
    if type(version) is not int or version != cls.VERSION:
        return MessageError(f"{cls.__name__}: schema version {version!r}, expected "
                            f"{cls.VERSION}")
    missing = [n for n in cls.SCHEMA if n not in body]
    if missing:
        return MessageError(f"{cls.__name__}: missing field {missing[0]}")
    extra = sorted(str(k) for k in body if k not in cls.SCHEMA)
    if extra:
        return MessageError(f"{cls.__name__}: unknown field {extra[0]}")
    try:
        for name, spec in cls.SCHEMA.items():
            spec.check_wire(name, body[name])
    except MessageError as reason:
        return reason
    return MessageError(f"{cls.__name__}: {exc}")  # msgspec's words, should the specs miss it
