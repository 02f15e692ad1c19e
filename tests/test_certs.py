"""`handover certs`: the cell's chain of trust, its names, its secrets' modes and its Zenoh
configs; and how the bus and `handover run --secure` use them."""

from __future__ import annotations

import datetime
import ipaddress
import json
import stat
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from cryptography.x509.verification import PolicyBuilder, Store, VerificationError

from handover import run
from handover.certs import FILES, LAPTOP_SERVICES, CellSpec, main, write_cell
from shared.bus import load_bus_config, zenoh_config
from shared.params import CONFIG_DIR

ROBOT_HOSTS = ("robot-pc.local", "192.168.10.2")


@pytest.fixture(scope="module")
def cell(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("certs") / "cell"
    assert main(["--out", str(out), "--robot-host", ROBOT_HOSTS[0], "--robot-host",
                 ROBOT_HOSTS[1], "--laptop-host", "laptop.local", "--port", "17447"]) == 0
    return out


def cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def key(path: Path):
    return serialization.load_pem_private_key(path.read_bytes(), password=None)


def json5(path: Path) -> dict:
    return json.loads("".join(line for line in path.read_text().splitlines(True)
                              if not line.lstrip().startswith("//")))


def common_name(c: x509.Certificate) -> str:
    return c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


def sans(c: x509.Certificate) -> set[str]:
    names = c.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    return {str(n.value) for n in names}


def test_the_ca_is_a_ten_year_p256_authority_for_these_two_machines_only(cell):
    ca = cert(cell / FILES.ca)
    assert isinstance(ca.public_key(), ec.EllipticCurvePublicKey)
    assert ca.public_key().curve.name == "secp256r1"
    years = (ca.not_valid_after_utc - ca.not_valid_before_utc).days / 365.25
    assert 9.9 < years < 10.1
    constraints = ca.extensions.get_extension_for_class(x509.BasicConstraints).value
    assert constraints.ca and constraints.path_length == 0
    assert key(cell / FILES.ca_key).public_key() == ca.public_key()


def test_the_robot_certificate_verifies_for_every_name_the_laptop_may_use(cell):
    ca, robot = cert(cell / FILES.ca), cert(cell / FILES.robot_cert)
    assert common_name(robot) == "robot"
    assert sans(robot) == {*ROBOT_HOSTS, "localhost", "127.0.0.1"}
    store = Store([ca])
    for name in (x509.DNSName("robot-pc.local"), x509.DNSName("localhost"),
                 x509.IPAddress(ipaddress.ip_address("192.168.10.2")),
                 x509.IPAddress(ipaddress.ip_address("127.0.0.1"))):
        chain = PolicyBuilder().store(store).build_server_verifier(name).verify(robot, [])
        assert chain[-1] == ca
    with pytest.raises(VerificationError):  # a name it was not made for
        PolicyBuilder().store(store).build_server_verifier(
            x509.DNSName("elsewhere.local")).verify(robot, [])
    assert key(cell / FILES.robot_key).public_key() == robot.public_key()


def test_the_laptop_certificate_is_a_client_certificate_of_the_same_ca(cell, tmp_path):
    ca, laptop = cert(cell / FILES.ca), cert(cell / FILES.laptop_cert)
    assert common_name(laptop) == "laptop"
    assert sans(laptop) == {"laptop.local"}
    verified = PolicyBuilder().store(Store([ca])).build_client_verifier().verify(laptop, [])
    assert verified.chain[-1] == ca
    assert key(cell / FILES.laptop_key).public_key() == laptop.public_key()
    # Another cell's CA does not vouch for it.
    other = tmp_path / "other"
    write_cell(other, CellSpec(robot_hosts=("robot-pc.local",)))
    with pytest.raises(VerificationError):
        PolicyBuilder().store(Store([cert(other / FILES.ca)])).build_client_verifier() \
            .verify(laptop, [])


def test_secrets_are_readable_by_their_owner_only(cell):
    secret = {FILES.ca_key, FILES.robot_key, FILES.laptop_key, FILES.dictionary,
              FILES.robot_client_config, FILES.laptop_config}
    assert stat.S_IMODE(cell.stat().st_mode) == 0o700
    for name in FILES.all():
        mode = stat.S_IMODE((cell / name).stat().st_mode)
        assert mode == (0o600 if name in secret else 0o644), name


def test_each_machine_has_its_own_strong_password_and_the_router_knows_both(cell):
    users = dict(line.split(":", 1) for line in
                 (cell / FILES.dictionary).read_text().splitlines())
    robot = json5(cell / FILES.robot_client_config)["transport"]["auth"]["usrpwd"]
    laptop = json5(cell / FILES.laptop_config)["transport"]["auth"]["usrpwd"]
    assert users == {robot["user"]: robot["password"], laptop["user"]: laptop["password"]}
    assert robot["user"] == "robot" and laptop["user"] == "laptop"
    assert robot["password"] != laptop["password"]
    assert all(len(p) >= 40 for p in users.values())  # 32 random bytes, base64


def test_zenoh_accepts_every_config_and_the_bus_resolves_its_files_beside_it(cell):
    for name in (FILES.router_config, FILES.robot_client_config, FILES.laptop_config):
        zenoh.Config.from_file(str(cell / name))
    router = load_bus_config(None, zenoh_config=str(cell / FILES.router_config))
    assert router.mode == "router" and router.listen == ("tls/0.0.0.0:17447",)
    zc = zenoh_config(router)
    tls = json.loads(zc.get_json("transport/link/tls"))
    assert tls["enable_mtls"] is True
    assert Path(tls["listen_certificate"]) == cell / FILES.robot_cert
    assert Path(tls["root_ca_certificate"]) == cell / FILES.ca
    assert Path(json.loads(zc.get_json("transport/auth/usrpwd/dictionary_file"))) \
        == cell / FILES.dictionary
    assert json.loads(zc.get_json("transport/link/protocols")) == ["tls"]


def test_the_laptop_connects_to_the_robot_hosts_and_robot_services_over_loopback(cell):
    laptop = json5(cell / FILES.laptop_config)
    assert laptop["mode"] == "client"
    assert laptop["connect"]["endpoints"] == [f"tls/{h}:17447" for h in ROBOT_HOSTS]
    tls = laptop["transport"]["link"]["tls"]
    assert tls["verify_name_on_connect"] and tls["enable_mtls"]
    assert (tls["connect_certificate"], tls["connect_private_key"]) == (
        FILES.laptop_cert, FILES.laptop_key)
    local = json5(cell / FILES.robot_client_config)
    assert local["connect"]["endpoints"] == ["tls/127.0.0.1:17447"]


def test_the_access_control_denies_by_default_and_gives_the_laptop_no_robot_topic(cell):
    acl = json5(cell / FILES.router_config)["access_control"]
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    policy = next(p for p in acl["policies"] if p["subjects"] == ["laptop"])
    subject = next(s for s in acl["subjects"] if s["id"] == "laptop")
    assert subject == {"id": "laptop", "cert_common_names": ["laptop"],
                       "usernames": ["laptop"]}
    ingress = [k for r in policy["rules"] for k in rules[r]["key_exprs"]
               if rules[r]["flows"] == ["ingress"]
               and {"put", "liveliness_token"} & set(rules[r]["messages"])]
    prefix = "handover/default"
    assert sorted(ingress) == sorted(
        [f"{prefix}/hand/**", f"{prefix}/events/headset_bridge"]
        + [f"{prefix}/health/{s}" for s in LAPTOP_SERVICES]
        + [f"{prefix}/alive/{s}" for s in LAPTOP_SERVICES])
    assert not any(k.startswith((f"{prefix}/robot", f"{prefix}/controller",
                                 f"{prefix}/gripper_module", f"{prefix}/sim"))
                   for k in ingress)


def test_an_existing_cell_is_kept_unless_forced(cell, tmp_path, capsys):
    out = tmp_path / "cell"
    assert main(["--out", str(out), "--robot-host", "robot-pc.local"]) == 0
    first = (out / FILES.ca).read_bytes()
    assert "laptop.json5" in capsys.readouterr().out  # says what goes where
    assert main(["--out", str(out), "--robot-host", "robot-pc.local"]) == 2
    assert "--force" in capsys.readouterr().err
    assert (out / FILES.ca).read_bytes() == first
    assert main(["--out", str(out), "--robot-host", "robot-pc.local", "--force"]) == 0
    assert (out / FILES.ca).read_bytes() != first


def test_a_bad_host_or_port_is_refused_with_its_reason(tmp_path, capsys):
    assert main(["--out", str(tmp_path / "c"), "--robot-host", "tcp/robot:7447"]) == 2
    assert "tcp/robot:7447" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "c"), "--robot-host", "r", "--port", "0"]) == 2
    assert not (tmp_path / "c").exists()


def test_a_router_bound_to_one_address_is_reached_there_and_certified_for_it(tmp_path):
    spec = CellSpec(robot_hosts=("robot-pc.local",), listen="10.1.2.3")
    write_cell(tmp_path / "c", spec)
    assert "10.1.2.3" in sans(cert(tmp_path / "c" / FILES.robot_cert))
    local = json5(tmp_path / "c" / FILES.robot_client_config)
    assert local["connect"]["endpoints"] == ["tls/10.1.2.3:7447"]


def test_the_secure_configs_win_over_the_loopback_bus_files(cell):
    loopback = CONFIG_DIR / "zenoh" / "loopback.toml"
    bus = load_bus_config(loopback, zenoh_config=str(cell / FILES.laptop_config))
    assert bus.mode == "client"
    assert bus.connect == tuple(f"tls/{h}:17447" for h in ROBOT_HOSTS)
    # A flag is more specific still.
    bus = load_bus_config(loopback, zenoh_config=str(cell / FILES.laptop_config),
                          connect=["tls/10.0.0.9:17447"])
    assert bus.connect == ("tls/10.0.0.9:17447",)
    # Named inside a bus file, a Zenoh config sits under the file's own table.
    named = cell.parent / "named.toml"
    named.write_text(f'[bus]\nzenoh_config = "cell/{FILES.laptop_config}"\n'
                     'connect = ["tls/10.0.0.8:17447"]\n')
    bus = load_bus_config(named)
    assert bus.connect == ("tls/10.0.0.8:17447",) and bus.mode == "client"
    assert Path(bus.zenoh_config) == cell / FILES.laptop_config


def test_run_secure_gives_every_service_its_machines_config(cell, tmp_path):
    robot = run.parse_args(["robot", "--secure", str(cell), "--logs", str(tmp_path)])
    configs = {name: args[args.index("--zenoh-config") + 1]
               for name, _, args in run.services_for(robot)}
    assert configs == {"simbot": str(cell / FILES.router_config),
                       "gripper": str(cell / FILES.robot_client_config),
                       "recorder": str(cell / FILES.robot_client_config)}
    laptop = run.parse_args(["laptop", "--secure", str(cell), "--logs", str(tmp_path)])
    services = {name: args for name, _, args in run.services_for(laptop)}
    assert set(services) == {"bridge", "recorder"}
    for args in services.values():
        assert args[args.index("--zenoh-config") + 1] == str(cell / FILES.laptop_config)
        assert args[args.index("--bus") + 1] == str(cell / FILES.bus)


def test_run_secure_refuses_a_missing_cell_and_the_simulation(cell, tmp_path, capsys):
    (tmp_path / FILES.laptop_config).write_text("{}")
    with pytest.raises(SystemExit):
        run.parse_args(["laptop", "--secure", str(tmp_path)])
    assert "missing cell.toml, ca.pem, laptop.pem, laptop-key.pem" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run.parse_args(["sim", "--secure", str(cell)])
    assert "sim runs on loopback" in capsys.readouterr().err


def test_the_laptop_serves_headsets_on_every_interface_the_simulation_on_loopback():
    laptop = run.parse_args(["laptop", "--web"])
    assert (laptop.udp, laptop.web) == ("0.0.0.0:5005", "0.0.0.0:8080")
    sim = run.parse_args(["sim", "--web", ":9000"])
    assert (sim.udp, sim.web) == ("127.0.0.1:5005", "127.0.0.1:9000")
    assert run.parse_args(["laptop", "--udp", "10.0.0.5:6000"]).udp == "10.0.0.5:6000"


def test_certificates_are_valid_from_now(cell):
    now = datetime.datetime.now(datetime.timezone.utc)
    for name in (FILES.ca, FILES.robot_cert, FILES.laptop_cert):
        c = cert(cell / name)
        assert c.not_valid_before_utc <= now < c.not_valid_after_utc
