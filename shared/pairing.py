"""Headset pairing: which headset the bridge listens to, proved with a key, not an address.

A headset client pairs once with a bridge and keeps the key; the bridge keeps the keys of
its paired headsets in a store. Pure code, no sockets: the bridge and the clients move
the bytes (docs/headset-protocol.md, "Pairing").

Pairing over UDP. The bridge shows a one-time code (8 characters, 40 bits, valid
`CODE_LIFETIME_S`, void after `CODE_ATTEMPTS` wrong tries). The client sends its name and
an X25519 public key, authenticated with the code; the bridge answers with its own public
key, authenticated with the new key. The key is HKDF(X25519 shared secret, salt = code):
someone who overhears the exchange learns nothing of it, and someone who does not know
the code cannot pair.

Frames over UDP. Every datagram of a paired client is sealed:
    MAGIC(4) | key id(8) | counter(8, big-endian) | payload | tag(16)
tag = HMAC-SHA256(key, everything before it), truncated to 16 bytes. The magic says the
direction (VHS1 headset to bridge, VHB1 bridge to headset) and is under the tag: a
datagram of one direction reflected back is refused, not taken for the other's. The counter is the
sender's clock in microseconds, made strictly increasing: the bridge takes a counter only
above the last it took from that key, so a recorded datagram sent again is refused.

The page (WebSocket) pairs with a token in its URL (`page_token`), checked before the
WebSocket opens; TLS then protects the session.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey, X25519PublicKey
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from shared.files import write_atomically

SEALED_MAGIC = b"VHS1"  # sealed by a headset, for the bridge (hand frames, bye)
PREVIEW_MAGIC = b"VHB1"  # sealed by the bridge, for its headset (previews)
PAIR_REQUEST_MAGIC = b"VHP1"
PAIR_ACCEPT_MAGIC = b"VHA1"
KEY_ID_BYTES, COUNTER_BYTES, TAG_BYTES, PUBLIC_BYTES = 8, 8, 16, 32
_HEADER = len(SEALED_MAGIC) + KEY_ID_BYTES + COUNTER_BYTES
MAX_NAME = 64
CODE_ALPHABET = "0123456789ABCDEFGHJKMNPQRSTVWXYZ"  # Crockford base32: no I, L, O, U
CODE_LENGTH = 8
CODE_LIFETIME_S = 600.0
CODE_ATTEMPTS = 5
_HKDF_INFO = b"vmc-handover headset pairing v1"


class PairingError(ValueError):
    """A message that fails pairing or authentication. `reason` is the counter name's tail
    (unpaired, unknown_key, bad_tag, replayed, malformed, bad_code, no_code)."""

    def __init__(self, reason: str, text: str) -> None:
        super().__init__(text)
        self.reason = reason


def key_id(key: bytes) -> bytes:
    return hashlib.sha256(b"key id" + key).digest()[:KEY_ID_BYTES]


def _tag(key: bytes, data: bytes) -> bytes:
    return hmac.new(key, data, hashlib.sha256).digest()[:TAG_BYTES]


# --- sealed datagrams -------------------------------------------------------------------

class Sealer:
    """A client's side of the sealed stream: `seal(payload)` with a strictly increasing
    counter (microseconds of its clock, so that a restarted client goes on above the
    counters it used before)."""

    def __init__(self, key: bytes, clock=time.time, magic: bytes = SEALED_MAGIC) -> None:
        if len(key) != 32:
            raise ValueError("a pairing key has 32 bytes")
        self.key, self.id, self.clock, self.magic = key, key_id(key), clock, magic
        self.counter = 0

    def seal(self, payload: bytes) -> bytes:
        self.counter = max(self.counter + 1, int(self.clock() * 1e6))
        head = self.magic + self.id + struct.pack(">Q", self.counter)
        return head + payload + _tag(self.key, head + payload)


def sealed_key_id(data: bytes, magic: bytes = SEALED_MAGIC) -> bytes:
    """The key id of a datagram sealed for this direction (PairingError if it is not)."""
    if data[:4] != magic:
        raise PairingError("unpaired", "not a sealed datagram: the sender is not paired "
                                       "(pair the headset with the code the bridge shows)")
    if len(data) < _HEADER + TAG_BYTES:
        raise PairingError("malformed", f"sealed datagram of {len(data)} bytes is too short")
    return data[4:4 + KEY_ID_BYTES]


def unseal(key: bytes, data: bytes, magic: bytes = SEALED_MAGIC) -> tuple[int, bytes]:
    """(counter, payload) of a datagram sealed with `key` for the direction `magic`;
    PairingError if it is not one or its tag fails."""
    sealed_key_id(data, magic)
    body, tag = data[:-TAG_BYTES], data[-TAG_BYTES:]
    if not hmac.compare_digest(_tag(key, body), tag):
        raise PairingError("bad_tag", "sealed datagram with a wrong tag (forged, corrupted, "
                                      "or sealed with another key)")
    (counter,) = struct.unpack(">Q", body[4 + KEY_ID_BYTES:_HEADER])
    return counter, body[_HEADER:]


# --- the one-time code and the exchange -------------------------------------------------

def new_code() -> str:
    return "".join(secrets.choice(CODE_ALPHABET) for _ in range(CODE_LENGTH))


def normalise_code(text: str) -> str:
    """A code as typed: any case, with dashes or spaces, O for 0 and I/L for 1."""
    s = text.upper().replace("-", "").replace(" ", "")
    s = s.replace("O", "0").replace("I", "1").replace("L", "1")
    if len(s) != CODE_LENGTH or any(c not in CODE_ALPHABET for c in s):
        raise PairingError("bad_code", f"pairing code {text!r}: expected {CODE_LENGTH} "
                                       "characters such as K7QD-M2XP")
    return s


def show_code(code: str) -> str:
    return f"{code[:4]}-{code[4:]}"


def _public_bytes(private: X25519PrivateKey) -> bytes:
    return private.public_key().public_bytes(serialization.Encoding.Raw,
                                             serialization.PublicFormat.Raw)


def _derive(private: X25519PrivateKey, peer_public: bytes, code: str, name: bytes,
            client_public: bytes, bridge_public: bytes) -> bytes:
    try:
        shared = private.exchange(X25519PublicKey.from_public_bytes(peer_public))
    except ValueError:  # a low-order point: no secret would come of it
        raise PairingError("malformed", "a public key no key can be agreed with") from None
    return HKDF(hashes.SHA256(), 32, salt=code.encode(),
                info=_HKDF_INFO + name + client_public + bridge_public).derive(shared)


@dataclass
class PairRequest:
    """A client's pairing in progress: `datagram` goes to the bridge; `finish(reply)`
    gives the key."""

    name: str
    code: str
    private: X25519PrivateKey = field(default_factory=X25519PrivateKey.generate)

    @property
    def datagram(self) -> bytes:
        name = self.name.encode()
        body = PAIR_REQUEST_MAGIC + bytes([len(name)]) + name + _public_bytes(self.private)
        return body + _tag(self.code.encode(), body)

    def finish(self, reply: bytes) -> bytes:
        if reply[:4] != PAIR_ACCEPT_MAGIC or len(reply) != 4 + PUBLIC_BYTES + TAG_BYTES:
            raise PairingError("malformed", "the bridge's answer is not a pairing accept")
        bridge_public = reply[4:4 + PUBLIC_BYTES]
        client_public = _public_bytes(self.private)
        key = _derive(self.private, bridge_public, self.code, self.name.encode(),
                      client_public, bridge_public)
        if not hmac.compare_digest(_tag(key, reply[:-TAG_BYTES] + client_public),
                                   reply[-TAG_BYTES:]):
            raise PairingError("bad_tag", "the bridge's answer does not prove the code: "
                                          "another program answered, or the code was wrong")
        return key


def parse_pair_request(data: bytes) -> tuple[str, bytes, bytes]:
    """(client name, its public key, the signed body) of a pairing request."""
    if data[:4] != PAIR_REQUEST_MAGIC or len(data) < 5:
        raise PairingError("malformed", "not a pairing request")
    n = data[4]
    if not 1 <= n <= MAX_NAME or len(data) != 5 + n + PUBLIC_BYTES + TAG_BYTES:
        raise PairingError("malformed", f"pairing request of {len(data)} bytes with a "
                                        f"name of {n}: wrong size")
    try:
        name = data[5:5 + n].decode()
    except UnicodeDecodeError:
        raise PairingError("malformed", "pairing request: the name is not UTF-8") from None
    if not name.isprintable():
        raise PairingError("malformed", "pairing request: unprintable name")
    return name, data[5 + n:5 + n + PUBLIC_BYTES], data[:-TAG_BYTES]


class CodeWindow:
    """The bridge's one-time code: open for CODE_LIFETIME_S, for one pairing, void after
    CODE_ATTEMPTS wrong tries (a new code must then be shown)."""

    def __init__(self, now: float, code: str | None = None) -> None:
        self.code = code or new_code()
        self.opened = now
        self.failures = 0
        self.used = False

    def open_at(self, now: float) -> bool:
        return not self.used and self.failures < CODE_ATTEMPTS \
            and now - self.opened <= CODE_LIFETIME_S

    def accept(self, data: bytes, now: float) -> tuple[str, bytes, bytes]:
        """(client name, key, reply datagram) for a good request; PairingError otherwise."""
        name, client_public, body = parse_pair_request(data)
        if not self.open_at(now):
            raise PairingError("no_code", "pairing request, but no pairing code is open "
                                          "(restart the bridge with --pair to show one)")
        if not hmac.compare_digest(_tag(self.code.encode(), body), data[-TAG_BYTES:]):
            self.failures += 1
            raise PairingError("bad_code", f"pairing request from {name!r} with a wrong "
                                           f"code ({self.failures} of {CODE_ATTEMPTS} tries)")
        private = X25519PrivateKey.generate()
        bridge_public = _public_bytes(private)
        key = _derive(private, client_public, self.code, name.encode(), client_public,
                      bridge_public)
        head = PAIR_ACCEPT_MAGIC + bridge_public
        self.used = True
        return name, key, head + _tag(key, head + client_public)


# --- the stores -------------------------------------------------------------------------

def default_store_dir() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config"
    return Path(base) / "vmc-handover"


def _write_private(path: Path, text: str) -> None:
    """Write atomically, readable by the owner only (it holds keys)."""
    write_atomically(path, text, mode=0o600)


@dataclass
class PairedClient:
    name: str
    key: bytes
    last_counter: int = 0  # not stored: a restarted bridge takes the next counter anew


class PairingStore:
    """The bridge's paired headsets and its page token, in a JSON file (mode 600)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.clients: dict[bytes, PairedClient] = {}
        self.page_token = ""
        if self.path.exists():
            self._load()
        if not self.page_token:
            self.page_token = secrets.token_urlsafe(24)
            self.save()

    def _load(self) -> None:
        try:
            data = json.loads(self.path.read_text())
            self.page_token = str(data.get("page_token", ""))
            for name, entry in data.get("clients", {}).items():
                self.add(name, bytes.fromhex(entry["key"]), save=False)
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise PairingError("malformed", f"pairing store {self.path}: {exc}") from None

    def add(self, name: str, key: bytes, save: bool = True) -> PairedClient:
        if len(key) != 32:
            raise PairingError("malformed", f"paired headset {name!r}: a key has 32 bytes")
        for kid, client in list(self.clients.items()):
            if client.name == name:  # pairing again replaces the old key
                del self.clients[kid]
        client = PairedClient(name, key)
        self.clients[key_id(key)] = client
        if save:
            self.save()
        return client

    def save(self) -> None:
        data = {"page_token": self.page_token,
                "clients": {c.name: {"key": c.key.hex()} for c in self.clients.values()}}
        _write_private(self.path, json.dumps(data, indent=2) + "\n")

    def open(self, data: bytes) -> tuple[PairedClient, bytes]:
        """(the client, the payload) of a sealed datagram from a paired client, its
        counter taken; PairingError (with the reason) otherwise."""
        client = self.clients.get(sealed_key_id(data))
        if client is None:
            raise PairingError("unknown_key", "sealed with a key this bridge did not pair")
        counter, payload = unseal(client.key, data)
        if counter <= client.last_counter:
            raise PairingError("replayed", f"counter {counter} not above {client.last_counter}"
                                           ": a datagram sent again, or out of order")
        client.last_counter = counter
        return client, payload

    def token_ok(self, token: str) -> bool:
        return bool(token) and hmac.compare_digest(token.encode(), self.page_token.encode())


def save_client_key(path: Path, name: str, key: bytes) -> None:
    """A headset client's key file (mode 600): its name and its key."""
    _write_private(Path(path), json.dumps({"name": name, "key": key.hex()}) + "\n")


def load_client_key(path: Path) -> tuple[str, bytes]:
    try:
        data = json.loads(Path(path).read_text())
        key = bytes.fromhex(data["key"])
        if len(key) != 32:
            raise ValueError("the key must have 32 bytes")
        return str(data["name"]), key
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise PairingError("malformed", f"headset key file {path}: {exc}") from None


def preshared_pair(store_path: Path, key_path: Path, name: str) -> bytes:
    """Pair a client without the exchange, for a cell started on one machine (simulation,
    tests): a fresh key goes into the bridge's store and the client's key file."""
    key = secrets.token_bytes(32)
    PairingStore(store_path).add(name, key)
    save_client_key(key_path, name, key)
    return key
