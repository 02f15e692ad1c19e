"""The page over HTTPS, as a Quest on the lab's Wi-Fi reaches it: with a certificate the
lab CA issued (the browser checks it against that CA), and with the self-signed one the
bridge makes on its first run when none is given (made once, kept, reused)."""

from __future__ import annotations

import datetime
import ipaddress
import ssl
import urllib.request
import uuid

import pytest

from handover.procs import ServiceGroup, free_port, free_udp_port, wait_until
from shared.bus import BusConfig, open_session
from tests.headset_page import CHROMIUM_FLAGS, EmulatedQuest, chromium
from tests.test_headset_page_e2e import Recorder

pytestmark = pytest.mark.e2e


def lab_ca_and_bridge_certificate(directory):
    """A lab CA, and a certificate it issued for the bridge at 127.0.0.1."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.timezone.utc)

    def name(text):
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, text)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(name("test lab CA"))
          .issuer_name(name("test lab CA")).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now)
          .not_valid_after(now + datetime.timedelta(days=1))
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .sign(ca_key, hashes.SHA256()))
    key = ec.generate_private_key(ec.SECP256R1())
    leaf = (x509.CertificateBuilder().subject_name(name("bridge")).issuer_name(ca.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now).not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName(
                [x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]), critical=False)
            .sign(ca_key, hashes.SHA256()))
    paths = {n: directory / f"{n}.pem" for n in ("ca", "cert", "key")}
    paths["ca"].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    paths["cert"].write_bytes(leaf.public_bytes(serialization.Encoding.PEM))
    paths["key"].write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                               serialization.PrivateFormat.PKCS8,
                                               serialization.NoEncryption()))
    return paths


def fetch(url: str, ca_file) -> int:
    context = ssl.create_default_context(cafile=str(ca_file))
    with urllib.request.urlopen(url, timeout=2.0, context=context) as response:
        return response.status


def run_bridge(tmp_path, extra, env=None):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="router", listen=(endpoint,),
                    prefix=f"handover/test/{uuid.uuid4().hex[:10]}")
    port = free_port()
    args = ["--mode", "client", "--connect", endpoint, "--prefix", bus.prefix,
            "--udp", f"127.0.0.1:{free_udp_port()}", "--web", f"127.0.0.1:{port}",
            "--tls", "on", "--calibration", str(tmp_path / "calibration.json"), *extra]
    return bus, args, f"https://127.0.0.1:{port}/"


def test_the_page_over_https_with_the_lab_cas_certificate_streams_over_wss(tmp_path):
    from playwright.sync_api import sync_playwright

    paths = lab_ca_and_bridge_certificate(tmp_path)
    bus, args, url = run_bridge(tmp_path, ["--cert", str(paths["cert"]),
                                           "--key", str(paths["key"])])
    with open_session(bus) as session, ServiceGroup() as group, sync_playwright() as p:
        seen = Recorder(session, bus.topics)
        group.start("bridge", "services.headset_bridge.service", args, tmp_path)

        def served() -> bool:
            group.check_alive()
            try:
                return fetch(url, paths["ca"]) == 200  # verified against the lab CA
            except OSError:
                return False

        assert wait_until(served, 30.0, 0.2)
        # A browser that does not know the lab CA refuses the page; one told to trust
        # the certificate (as a Quest with the CA installed does) streams over wss.
        browser = p.chromium.launch(executable_path=chromium(), args=CHROMIUM_FLAGS)
        page = browser.new_context().new_page()
        with pytest.raises(Exception, match="CERT"):
            page.goto(url)
        trusting = browser.new_context(ignore_https_errors=True)
        quest = EmulatedQuest(trusting, url)
        quest.start()
        assert wait_until(lambda: seen.health.get("headset_bridge", {}).get("received.web", 0)
                          > 20, 10.0), "no hands over wss"
        browser.close()
        seen.close()


def served_over_https(group: ServiceGroup, url: str, cert) -> bool:
    group.check_alive()
    try:
        return cert.is_file() and fetch(url, cert) == 200
    except OSError:
        return False


def test_a_self_signed_certificate_is_made_once_and_kept(tmp_path, monkeypatch):
    env_dir = tmp_path / "config"
    cert = env_dir / "vmc-handover" / "tls" / "bridge-cert.pem"
    monkeypatch.setenv("XDG_CONFIG_HOME", str(env_dir))  # the bridge process inherits it
    made = []
    for _ in range(2):
        bus, args, url = run_bridge(tmp_path, [])
        with open_session(bus), ServiceGroup() as group:
            group.start("bridge", "services.headset_bridge.service", args, tmp_path)
            assert wait_until(lambda g=group, u=url: served_over_https(g, u, cert),
                              30.0, 0.2), "no HTTPS with the made certificate"
            made.append(cert.read_bytes())
    assert made[0] == made[1]  # kept: the browser's exception stays valid
    assert oct(cert.with_name("bridge-key.pem").stat().st_mode & 0o777) == "0o600"
