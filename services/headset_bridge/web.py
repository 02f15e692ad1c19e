"""The bridge's web server: the WebXR page and its WebSocket on one port (aiohttp).

It runs its own asyncio loop on a thread and never decides anything: what a page sends
goes into a bounded queue as (client id, message) for the bridge's loop, which validates,
pairs and answers through `send`. It serves the page (web/), the JavaScript libraries the
page imports (installed by scripts/setup into node_modules/, never fetched from a CDN: the
lab has no internet), and /ws.

TLS: with a certificate (the lab CA's, or one made on first run by `ensure_certificate`)
it serves HTTPS, which a Quest's browser needs over Wi-Fi for an immersive session; on a
loopback address plain HTTP is enough (USB: `adb reverse tcp:PORT tcp:PORT`, and the
browser treats http://localhost as secure).
"""

from __future__ import annotations

import asyncio
import datetime
import hmac
import ipaddress
import logging
import queue
import ssl
import threading
from dataclasses import dataclass
from pathlib import Path

from aiohttp import WSMsgType, web

from shared.ports import in_use

PAGE_DIR = Path(__file__).with_name("web")
# URL prefix -> the folder of an npm package the page imports (see the page's import map).
LIBRARIES = {"three": "three/build", "iwer": "iwer/build", "msgpack": "@msgpack/msgpack/dist.esm"}
MAX_WS_MESSAGE = 65536  # aiohttp closes a connection sending more; the codec's limit is lower
INBOX_SIZE = 2048


@dataclass(frozen=True)
class WebConfig:
    host: str
    port: int
    cert: Path | None = None  # PEM certificate (chain) and key: HTTPS; None: plain HTTP
    key: Path | None = None
    token: str = ""  # the page's pairing token: the WebSocket opens only with it


def node_modules() -> Path:
    """The project's node_modules (scripts/setup runs npm ci at the project root)."""
    for parent in Path(__file__).resolve().parents:
        if (parent / "package.json").is_file():
            return parent / "node_modules"
    return Path.cwd() / "node_modules"


def missing_libraries(root: Path | None = None) -> list[str]:
    root = root or node_modules()
    return [name for name, sub in LIBRARIES.items() if not (root / sub).is_dir()]


def ensure_certificate(directory: Path, host: str, log: logging.Logger) -> tuple[Path, Path]:
    """A self-signed certificate for `host`, made once and kept in `directory` (the
    browser asks the person to accept it once; the lab CA's certificate avoids that)."""
    cert, key = directory / "bridge-cert.pem", directory / "bridge-key.pem"
    if cert.is_file() and key.is_file():
        return cert, key
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    directory.mkdir(parents=True, exist_ok=True)
    private = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"handover bridge {host}")])
    names: list[x509.GeneralName] = [x509.DNSName("localhost")]
    try:
        names.append(x509.IPAddress(ipaddress.ip_address(host)))
    except ValueError:
        names.append(x509.DNSName(host))
    now = datetime.datetime.now(datetime.timezone.utc)
    certificate = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
                   .public_key(private.public_key()).serial_number(x509.random_serial_number())
                   .not_valid_before(now - datetime.timedelta(minutes=5))
                   .not_valid_after(now + datetime.timedelta(days=825))
                   .add_extension(x509.SubjectAlternativeName(names), critical=False)
                   .sign(private, hashes.SHA256()))
    key.write_bytes(private.private_bytes(serialization.Encoding.PEM,
                                          serialization.PrivateFormat.PKCS8,
                                          serialization.NoEncryption()))
    key.chmod(0o600)
    cert.write_bytes(certificate.public_bytes(serialization.Encoding.PEM))
    log.info("made a self-signed certificate for %s in %s", host, directory)
    return cert, key


class PageServer:
    """Serves the page and its WebSocket on a thread. `inbox` holds (client, message):
    bytes or str as received, or None when that client's socket closed."""

    def __init__(self, config: WebConfig, log: logging.Logger, libraries: Path | None = None
                 ) -> None:
        self.config = config
        self.log = log
        self.libraries = libraries or node_modules()
        self.inbox: queue.Queue = queue.Queue(INBOX_SIZE)
        self.dropped = 0  # messages the full inbox could not take
        self.refused: list[str] = []  # WebSockets refused for their token (appended here)
        self._sockets: dict[int, web.WebSocketResponse] = {}
        self._next_id = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner: web.AppRunner | None = None
        self._thread = threading.Thread(target=self._serve, name="web", daemon=True)
        self._ready = threading.Event()
        self._error: BaseException | None = None

    @property
    def scheme(self) -> str:
        return "https" if self.config.cert else "http"

    def start(self) -> None:
        missing = missing_libraries(self.libraries)
        if missing:
            raise RuntimeError(f"the page's JavaScript libraries {missing} are not in "
                               f"{self.libraries}: run scripts/setup (npm ci)")
        self._thread.start()
        self._ready.wait(10.0)
        if self._error is not None:
            taken = in_use(self._error, "tcp", (self.config.host, self.config.port),
                           "the bridge's headset page port")
            if taken is not None:
                raise taken from None
            raise RuntimeError(f"web server on {self.config.host}:{self.config.port}: "
                               f"{self._error}") from self._error

    def send(self, client: int, data: bytes) -> None:
        """Thread-safe: queue a binary message to one client (dropped if it is gone)."""
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._send_now, client, data)

    def disconnect(self, client: int) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(
                lambda: self._loop.create_task(self._close(client)))

    def stop(self) -> None:
        if self._loop is not None and self._thread.is_alive():
            asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop).result(5.0)
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5.0)

    # --- on the server's thread ----------------------------------------------------------

    def _serve(self) -> None:
        self._loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._start_site())
        except BaseException as exc:  # reported to start() rather than lost on this thread
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        self._loop.run_forever()

    async def _start_site(self) -> None:
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._websocket)
        app.router.add_static("/page/", PAGE_DIR, show_index=False)
        for prefix, sub in LIBRARIES.items():
            app.router.add_static(f"/lib/{prefix}/", self.libraries / sub, show_index=False)
        self._runner = web.AppRunner(app, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.config.host, self.config.port,
                           ssl_context=self._ssl_context())
        await site.start()

    def _ssl_context(self) -> ssl.SSLContext | None:
        if self.config.cert is None:
            return None
        context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
        context.load_cert_chain(self.config.cert, self.config.key)
        return context

    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(PAGE_DIR / "index.html",
                                headers={"Cache-Control": "no-store"})

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        token = request.query.get("token", "")
        if not hmac.compare_digest(token.encode(), self.config.token.encode()) \
                or not self.config.token:
            self.refused.append(f"{request.remote}: "
                                + ("a wrong token" if token else "no token"))
            return web.Response(status=403, text="not paired: open the page with the link "
                                                  "(and its token) the bridge printed")
        ws = web.WebSocketResponse(max_msg_size=MAX_WS_MESSAGE, heartbeat=5.0)
        await ws.prepare(request)
        self._next_id += 1
        client = self._next_id
        self._sockets[client] = ws
        self.log.info("page %d connected from %s", client, request.remote)
        try:
            async for msg in ws:
                if msg.type in (WSMsgType.BINARY, WSMsgType.TEXT):
                    self._put(client, msg.data)
                elif msg.type == WSMsgType.ERROR:
                    self._put(client, f"websocket error: {ws.exception()}")
        finally:
            self._sockets.pop(client, None)
            self._put(client, None)
            self.log.info("page %d disconnected (%s)", client, ws.close_code)
        return ws

    def _put(self, client: int, message) -> None:
        try:
            self.inbox.put_nowait((client, message))
        except queue.Full:
            self.dropped += 1

    def _send_now(self, client: int, data: bytes) -> None:
        ws = self._sockets.get(client)
        if ws is not None and not ws.closed:
            self._loop.create_task(self._send_safely(ws, data))

    @staticmethod
    async def _send_safely(ws: web.WebSocketResponse, data: bytes) -> None:
        try:
            await ws.send_bytes(data)
        except (ConnectionError, RuntimeError):
            pass  # the page went away; its close reaches the bridge as None

    async def _close(self, client: int) -> None:
        ws = self._sockets.get(client)
        if ws is not None:
            await ws.close(code=4000, message=b"refused")

    async def _shutdown(self) -> None:
        for ws in list(self._sockets.values()):
            await ws.close()
        if self._runner is not None:
            await self._runner.cleanup()
