"""`handover certs`: the keys, certificates, credentials and Zenoh configs of a secure
two-machine cell (docs/deployment.md, "The secure cell").

    handover certs --out cell --robot-host robot-pc.local [--robot-host 192.168.1.10]
                   [--laptop-host laptop.local] [--listen 0.0.0.0] [--port 7447]

It writes into --out:

    ca.pem              the lab CA's certificate (EC P-256, 10 years): both machines
    ca-key.pem          the CA's private key: on neither machine (keep it offline; it
                        issues certificates that both machines trust)
    robot.pem           the robot PC's certificate (CN "robot"; SANs: the robot hosts,
    robot-key.pem         localhost and 127.0.0.1) and its private key
    laptop.pem          the laptop's certificate (CN "laptop") and its private key
    laptop-key.pem
    usrpwd.txt          the router's user:password dictionary (robot and laptop)
    robot.json5         the router's Zenoh config: TLS listener, mTLS, the dictionary,
                        access control (default deny)
    robot-client.json5  the robot PC's other services (gripper module, recorder,
                        `handover robot`): clients of the router over loopback TLS
    laptop.json5        the laptop's services (bridge, recorder): clients of the router
    cell.toml           the cell's topic prefix (a bus file the ACL was written for)

Private keys, the dictionary and the configs that hold a password are mode 0600. The
paths inside the configs are file names relative to the config itself: `handover`
resolves them where the config lies, so the folder can be copied anywhere.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import os
import secrets
import sys
from dataclasses import dataclass, field
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from shared.topics import DEFAULT_PREFIX, Topics

PORT = 7447
VALIDITY = datetime.timedelta(days=3652)  # ten years: a lab cell, remade with --force
ROBOT, LAPTOP = "robot", "laptop"  # certificate common names and user names
LOOPBACK_NAMES = ("localhost", "127.0.0.1")

# Every message kind the access control knows (zenoh 1.x).
ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply",
                "declare_queryable", "liveliness_token", "liveliness_query",
                "declare_liveliness_subscriber"]
# What the laptop's services publish (services/headset_bridge, services/recorder): the
# hand (hand/target, hand/skeleton, hand/object), the bridge's events and health, the
# recorder's health, and their liveliness tokens. Nothing under robot/, controller/,
# gripper_module/ or sim/.
LAPTOP_SERVICES = ("headset_bridge", "recorder")

SECRET_MODE = 0o600
PUBLIC_MODE = 0o644


@dataclass(frozen=True)
class CellFiles:
    """The names of a cell's files inside its folder."""

    ca: str = "ca.pem"
    ca_key: str = "ca-key.pem"
    robot_cert: str = "robot.pem"
    robot_key: str = "robot-key.pem"
    laptop_cert: str = "laptop.pem"
    laptop_key: str = "laptop-key.pem"
    dictionary: str = "usrpwd.txt"
    router_config: str = "robot.json5"
    robot_client_config: str = "robot-client.json5"
    laptop_config: str = "laptop.json5"
    bus: str = "cell.toml"

    def all(self) -> tuple[str, ...]:
        return tuple(getattr(self, f) for f in self.__dataclass_fields__)


FILES = CellFiles()


@dataclass(frozen=True)
class CellSpec:
    """What a cell is made for. robot_hosts: the names and addresses the laptop reaches the
    robot PC by (the robot certificate's SANs; the laptop connects to them in order).
    listen: the address the router binds (0.0.0.0: every interface)."""

    robot_hosts: tuple[str, ...]
    laptop_hosts: tuple[str, ...] = ()
    listen: str = "0.0.0.0"
    port: int = PORT
    prefix: str = DEFAULT_PREFIX
    robot_password: str = field(default_factory=lambda: secrets.token_urlsafe(32))
    laptop_password: str = field(default_factory=lambda: secrets.token_urlsafe(32))

    def __post_init__(self) -> None:
        if not self.robot_hosts:
            raise ValueError("at least one --robot-host: the name the laptop reaches the "
                             "robot PC by")
        for host in self.robot_hosts + self.laptop_hosts + (self.listen,):
            if not host or any(c in host for c in "/: ") and not _is_ip(host):
                raise ValueError(f"host {host!r}: a host name or an IP address")
        if not 0 < self.port < 65536:
            raise ValueError(f"port {self.port}: 1-65535")
        Topics(self.prefix)  # validates the prefix

    @property
    def robot_names(self) -> tuple[str, ...]:
        """The robot certificate's SANs: its hosts, the listen address when it is one
        address, and loopback (the robot PC's own services connect over it)."""
        names = list(self.robot_hosts)
        if not _is_wildcard(self.listen):
            names.append(self.listen)
        names += LOOPBACK_NAMES
        return tuple(dict.fromkeys(names))

    @property
    def local_host(self) -> str:
        """Where the robot PC's own services reach the router."""
        return "127.0.0.1" if _is_wildcard(self.listen) else self.listen


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def _is_wildcard(host: str) -> bool:
    return _is_ip(host) and ipaddress.ip_address(host).is_unspecified


def _endpoint(host: str, port: int) -> str:
    if _is_ip(host) and ipaddress.ip_address(host).version == 6:
        host = f"[{host}]"
    return f"tls/{host}:{port}"


def _general_name(host: str) -> x509.GeneralName:
    return x509.IPAddress(ipaddress.ip_address(host)) if _is_ip(host) else x509.DNSName(host)


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "vmc-handover cell"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def make_ca(now: datetime.datetime) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """The lab CA: issues the two machines' certificates and nothing else (path length
    0)."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = _name("vmc-handover lab CA")
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + VALIDITY)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=True,
                                         crl_sign=True, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def make_leaf(common_name: str, hosts: tuple[str, ...], ca_key: ec.EllipticCurvePrivateKey,
              ca_cert: x509.Certificate, now: datetime.datetime
              ) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A machine's certificate, for both ends of a TLS link (server and client auth):
    the robot PC's router serves with it and its own services connect with it."""
    key = ec.generate_private_key(ec.SECP256R1())
    builder = (x509.CertificateBuilder().subject_name(_name(common_name))
               .issuer_name(ca_cert.subject).public_key(key.public_key())
               .serial_number(x509.random_serial_number())
               .not_valid_before(now - datetime.timedelta(minutes=5))
               .not_valid_after(now + VALIDITY)
               .add_extension(x509.BasicConstraints(ca=False, path_length=None),
                              critical=True)
               .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                            key_encipherment=False, data_encipherment=False,
                                            key_agreement=False, key_cert_sign=False,
                                            crl_sign=False, encipher_only=False,
                                            decipher_only=False), critical=True)
               .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                     ExtendedKeyUsageOID.CLIENT_AUTH]),
                              critical=False)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                              critical=False)
               .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                   ca_key.public_key()), critical=False))
    if hosts:
        builder = builder.add_extension(
            x509.SubjectAlternativeName([_general_name(h) for h in hosts]), critical=False)
    return key, builder.sign(ca_key, hashes.SHA256())


def access_control(prefix: str) -> dict:
    """The router's access control: default deny; the robot PC may do anything; the
    laptop may read the whole cell and publish only the hand and its own services'
    health, events and liveliness. Rules act on the router's links (ingress: what a
    machine sends in; egress: what the router passes out to it), so a laptop that is
    compromised cannot command the arm: its torque, gripper and robot requests end at
    the router."""
    cell = f"{prefix}/**"
    laptop_puts = [f"{prefix}/hand/**"]
    laptop_tokens = []
    for service in LAPTOP_SERVICES:
        laptop_puts.append(f"{prefix}/health/{service}")
        laptop_tokens.append(f"{prefix}/alive/{service}")
    laptop_puts.append(f"{prefix}/events/headset_bridge")
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {"id": "robot_all", "messages": ALL_MESSAGES, "flows": ["ingress", "egress"],
             "permission": "allow", "key_exprs": ["**"]},
            {"id": "laptop_publish", "messages": ["put"], "flows": ["ingress"],
             "permission": "allow", "key_exprs": laptop_puts},
            {"id": "laptop_presence", "messages": ["liveliness_token"], "flows": ["ingress"],
             "permission": "allow", "key_exprs": laptop_tokens},
            # Read-only: subscribe and ask who is alive, anywhere in the cell.
            {"id": "laptop_watch", "messages": ["declare_subscriber", "liveliness_query",
                                                "declare_liveliness_subscriber"],
             "flows": ["ingress"], "permission": "allow", "key_exprs": [cell]},
            # What the router passes to the laptop: the cell's samples, who is alive, and
            # who subscribes (so that a publisher knows it has readers).
            {"id": "laptop_receive", "messages": ["put", "liveliness_token",
                                                  "declare_subscriber"],
             "flows": ["egress"], "permission": "allow", "key_exprs": [cell]},
        ],
        "subjects": [
            {"id": "robot_pc", "cert_common_names": [ROBOT], "usernames": [ROBOT]},
            {"id": "laptop", "cert_common_names": [LAPTOP], "usernames": [LAPTOP]},
        ],
        "policies": [
            {"id": "robot_pc", "rules": ["robot_all"], "subjects": ["robot_pc"]},
            {"id": "laptop", "rules": ["laptop_publish", "laptop_presence", "laptop_watch",
                                       "laptop_receive"], "subjects": ["laptop"]},
        ],
    }


def _tls_only(tls: dict) -> dict:
    # Only TLS links: a plain TCP endpoint given by mistake fails instead of opening the
    # cell unencrypted.
    return {"link": {"protocols": ["tls"], "tls": tls}}


def router_config(spec: CellSpec) -> dict:
    return {
        "mode": "router",
        "listen": {"endpoints": [_endpoint(spec.listen, spec.port)]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            **_tls_only({"root_ca_certificate": FILES.ca,
                         "listen_certificate": FILES.robot_cert,
                         "listen_private_key": FILES.robot_key,
                         # Not close_link_on_expiration: zenoh 1.10's router panics
                         # when such a link closes.
                         "enable_mtls": True}),
            "auth": {"usrpwd": {"dictionary_file": FILES.dictionary}},
        },
        "access_control": access_control(spec.prefix),
    }


def client_config(endpoints: list[str], cert: str, key: str, user: str,
                  password: str) -> dict:
    return {
        "mode": "client",
        "connect": {"endpoints": endpoints},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            **_tls_only({"root_ca_certificate": FILES.ca,
                         "connect_certificate": cert,
                         "connect_private_key": key,
                         # Without it a Zenoh client does not present its certificate.
                         "enable_mtls": True,
                         "verify_name_on_connect": True}),
            "auth": {"usrpwd": {"user": user, "password": password}},
        },
    }


def _json5(header: str, config: dict) -> str:
    lines = "".join(f"// {line}\n" if line else "//\n" for line in header.splitlines())
    return lines + json.dumps(config, indent=2) + "\n"


def cell_contents(spec: CellSpec, now: datetime.datetime | None = None
                  ) -> dict[str, tuple[bytes, int]]:
    """Every file of a cell: name -> (contents, mode)."""
    now = now or datetime.datetime.now(datetime.timezone.utc)
    ca_key, ca_cert = make_ca(now)
    robot_key, robot_cert = make_leaf(ROBOT, spec.robot_names, ca_key, ca_cert, now)
    laptop_key, laptop_cert = make_leaf(LAPTOP, spec.laptop_hosts, ca_key, ca_cert, now)

    def pem(cert: x509.Certificate) -> tuple[bytes, int]:
        return cert.public_bytes(serialization.Encoding.PEM), PUBLIC_MODE

    def secret_key(key: ec.EllipticCurvePrivateKey) -> tuple[bytes, int]:
        return key.private_bytes(serialization.Encoding.PEM,
                                 serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption()), SECRET_MODE

    note = ("\n\nWritten by `handover certs`. File names are relative to this file (handover"
            "\nresolves them); another Zenoh tool must be started in this folder.")
    robot_endpoint = [_endpoint(h, spec.port) for h in spec.robot_hosts]
    local_endpoint = [_endpoint(spec.local_host, spec.port)]
    return {
        FILES.ca: pem(ca_cert),
        FILES.ca_key: secret_key(ca_key),
        FILES.robot_cert: pem(robot_cert),
        FILES.robot_key: secret_key(robot_key),
        FILES.laptop_cert: pem(laptop_cert),
        FILES.laptop_key: secret_key(laptop_key),
        FILES.dictionary: (f"{ROBOT}:{spec.robot_password}\n"
                           f"{LAPTOP}:{spec.laptop_password}\n".encode(), SECRET_MODE),
        FILES.router_config: (_json5(
            "The robot PC's Zenoh router (simbot or the Franka driver): TLS with client\n"
            "certificates, user/password, access control." + note,
            router_config(spec)).encode(), PUBLIC_MODE),
        FILES.robot_client_config: (_json5(
            "The robot PC's other services: clients of its router over loopback TLS.\n"
            "Holds the robot's password." + note,
            client_config(local_endpoint, FILES.robot_cert, FILES.robot_key, ROBOT,
                          spec.robot_password)).encode(), SECRET_MODE),
        FILES.laptop_config: (_json5(
            "The laptop's services (headset bridge, recorder): clients of the robot PC's\n"
            "router. Holds the laptop's password." + note,
            client_config(robot_endpoint, FILES.laptop_cert, FILES.laptop_key, LAPTOP,
                          spec.laptop_password)).encode(), SECRET_MODE),
        FILES.bus: (f"# Written by `handover certs`: the cell's topic prefix, which the\n"
                    f"# router's access control names. Endpoints come from the .json5.\n"
                    f"[bus]\nprefix = {json.dumps(spec.prefix)}\n".encode(), PUBLIC_MODE),
    }


def write_cell(out: Path, spec: CellSpec, force: bool = False) -> list[Path]:
    """Write a cell into `out` (made 0700 if new). An existing cell is kept unless
    `force`: remaking it invalidates the other machine's copy."""
    existing = [name for name in FILES.all() if (out / name).exists()]
    if existing and not force:
        raise FileExistsError(f"{out} already holds a cell ({', '.join(existing)}); "
                              "--force replaces it (then copy the new files to both "
                              "machines)")
    if not out.exists():
        out.mkdir(parents=True, mode=0o700)
    written = []
    for name, (data, mode) in cell_contents(spec).items():
        path = out / name
        # Created with its final mode, so a secret is never readable by others.
        if path.exists():
            path.unlink()
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(path, mode)  # whatever the umask
        written.append(path)
    return written


def instructions(out: Path, spec: CellSpec) -> str:
    robot_files = [FILES.ca, FILES.robot_cert, FILES.robot_key, FILES.dictionary,
                   FILES.router_config, FILES.robot_client_config, FILES.bus]
    laptop_files = [FILES.ca, FILES.laptop_cert, FILES.laptop_key, FILES.laptop_config,
                    FILES.bus]
    braces = "{" + ",".join(laptop_files) + "}"
    return "\n".join([
        f"Robot PC (the router listens on {_endpoint(spec.listen, spec.port)}; open TCP "
        f"port {spec.port} to the laptop):",
        f"  {' '.join(robot_files)}",
        f"  then: handover run robot --secure {out}",
        "Laptop (connects to " + ", ".join(_endpoint(h, spec.port)
                                           for h in spec.robot_hosts) + "):",
        f"  {' '.join(laptop_files)}",
        f"  e.g.  scp {out}/{braces} LAPTOP:cell/",
        "  then: handover run laptop --secure cell",
        f"Neither machine: {FILES.ca_key} (the CA's key; keep it offline). Copy the files "
        "with their modes (keys and configs with passwords: 0600) over a channel you "
        "trust.",
        f"Topic prefix: {spec.prefix} (in {FILES.bus}; the access control is written "
        "for it).",
    ])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover certs", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path, help="the cell's folder")
    p.add_argument("--robot-host", action="append", required=True, metavar="HOST",
                   help="a name or address the laptop reaches the robot PC by (repeat for "
                        "several); the robot certificate is valid for these")
    p.add_argument("--laptop-host", action="append", default=[], metavar="HOST",
                   help="the laptop's names or addresses (its certificate's SANs)")
    p.add_argument("--listen", default="0.0.0.0", metavar="ADDRESS",
                   help="the address the router binds on the robot PC (default: every "
                        "interface)")
    p.add_argument("--port", type=int, default=PORT, help="the router's TLS port")
    p.add_argument("--prefix", default=DEFAULT_PREFIX,
                   help="the cell's topic prefix (the access control is written for it)")
    p.add_argument("--force", action="store_true", help="replace an existing cell")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        spec = CellSpec(robot_hosts=tuple(args.robot_host),
                        laptop_hosts=tuple(args.laptop_host), listen=args.listen,
                        port=args.port, prefix=args.prefix)
        written = write_cell(args.out, spec, force=args.force)
    except (ValueError, FileExistsError) as exc:
        print(f"handover certs: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {len(written)} files to {args.out}:")
    for path in written:
        print(f"  {oct(path.stat().st_mode & 0o777)[2:]}  {path.name}")
    print(instructions(args.out, spec))
    return 0


if __name__ == "__main__":
    sys.exit(main())
