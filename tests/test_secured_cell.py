"""A secured cell on real zenoh sessions over loopback, real TLS, no mocks: the kernel, the
emulated Franka's driver node (PyBullet DIRECT, in real time), a recorder and two operators'
clients, each on the session of its role with its own certificate.

A peer without a certificate, with one from another CA, or with one of the cell's CA under a name
the cell does not know gets no state and moves nothing, tried on every port the cell listens on;
an operator's certificate cannot send joint references; an operator's command is bound to its
certificate; the authorised peers work. Config errors name file, field and value; in a cell that
is not secured, every peer listens on loopback only and the kernel checks the operators."""

from __future__ import annotations

import json
import os
import socket
import stat
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
import zenoh
from cryptography import x509

from skillcell.bus.certs import write_certs
from skillcell.bus.driver_node import DriverNode
from skillcell.bus.keys import Keys
from skillcell.bus.log import BusRecorder
from skillcell.bus.remote import Remote
from skillcell.bus.session import open_session
from skillcell.cli import main
from skillcell.config import Cell, load_cell
from skillcell.errors import SkillcellError
from skillcell.kernel import Kernel
from skillcell.placement import home_placements
from skillcell.planning.gtn import GTN
from skillcell.plugins import load_driver

pytestmark = pytest.mark.realtime

ROOT = Path(__file__).resolve().parents[1]
SECURED = ROOT / "cells" / "secured" / "scrabble-task1.yaml"
TASK1 = ROOT / "cells" / "scrabble-task1.yaml"
OPERATORS = ["alice", "bob"]
STRANGER = "mallory"        # a certificate of the cell's CA under a name the cell does not know
ATTACK_S = 1.5              # s an attacker listens and sends joint references
MOVE = np.array([0.4, 0, 0, 0, 0, 0, 0])   # rad: what an attacker's reference asks of the arm


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening() -> set[tuple[str, int]]:
    """(address, port) of every TCP socket of this process that listens."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:   # 0A: LISTEN
                address, port = fields[1].split(":")
                found.add((_address(address), int(port, 16)))
    return found


def _address(hex_text: str) -> str:
    raw = bytes.fromhex(hex_text)
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))   # little-endian words
    return socket.inet_ntop(socket.AF_INET if len(raw) == 4 else socket.AF_INET6, words)


def secured_config(tmp: Path, certs: Path, port: int) -> Path:
    """The shipped secured example with its own kernel port, certificates and operators."""
    raw = yaml.safe_load(SECURED.read_text())
    raw["bus"].update(listen=[f"tls/127.0.0.1:{port}"], operators=OPERATORS)
    raw["bus"]["tls"]["certs"] = str(certs)
    path = tmp / "secured.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def attacker_config(port: int, tls: dict | None) -> zenoh.Config:
    """A peer that listens nowhere and connects to ``port`` only (TLS with ``tls``, else TCP)."""
    conf = zenoh.Config()
    for key, value in (("mode", "peer"), ("scouting/multicast/enabled", False),
                       ("listen/endpoints", []),
                       ("connect/endpoints", [f"{'tls' if tls else 'tcp'}/127.0.0.1:{port}"]),
                       ("connect/timeout_ms", 1000), ("connect/exit_on_failure", False)):
        conf.insert_json5(key, json.dumps(value))
    if tls:
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    return conf


def wait_event(remote: Remote, kind: str, timeout: float = 10.0, **match) -> dict:
    for event in remote.events(timeout):
        if event["kind"] == kind and all(event.get(k) == v for k, v in match.items()):
            return event
    raise AssertionError(f"no {kind} event {match} within {timeout} s")


class SecuredCell:
    """Kernel, driver node, recorder and two operators' clients, each on its role's session."""

    def __init__(self, cell: Cell, tmp: Path) -> None:
        self.cell, self.keys = cell, Keys(cell.name)
        before = listening()
        self.kernel_session = open_session(cell, "kernel")
        self.kernel = Kernel(cell, self.kernel_session, GTN(cell, [], [], {}), {})
        self.device = load_driver(cell, gui=False)
        self.device.reset(cell.robot.home, cell.robot.gripper_max, home_placements(cell))
        self.driver_session = open_session(cell, "driver")
        self.node = DriverNode(cell, self.device, self.driver_session)
        self._loop = threading.Thread(target=self.node.run, daemon=True)
        self._loop.start()
        self.recorder_session = open_session(cell, "recorder")
        self.recorder = BusRecorder(self.recorder_session, cell.name, tmp / "secured.mcap")
        self.alice = Remote(cell, operator="alice")
        self.bob = Remote(cell, operator="bob")
        self.alice.wait_for_kernel()
        self.bob.wait_for_kernel()
        deadline = time.monotonic() + 10
        while self.kernel.driver_status != "alive" and time.monotonic() < deadline:
            time.sleep(0.05)
        self.ports = listening() - before

    def joints(self) -> np.ndarray:
        return self.device.state().joints

    def close(self) -> None:
        for client in (self.alice, self.bob):
            client.close()
        self.recorder.close()
        self.recorder_session.close()
        self.node.close()
        self._loop.join(timeout=5)
        self.node.undeclare()
        self.driver_session.close()
        self.kernel.close()
        self.kernel_session.close()
        self.device.close()


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> dict[str, Path]:
    """The cell's certificates (and a stranger's of the same CA), and another CA's."""
    cell = load_cell(SECURED)
    own, other = tmp_path_factory.mktemp("certs"), tmp_path_factory.mktemp("other-ca")
    names = [*cell.bus.tls.identities.values(), *OPERATORS, STRANGER]
    write_certs(own, cell.name, names)
    write_certs(other, cell.name, names)   # the same names, signed by another CA
    return {"own": own, "other": other}


@pytest.fixture(scope="module")
def rig(tmp_path_factory, certs) -> Iterator[SecuredCell]:
    tmp = tmp_path_factory.mktemp("secured")
    cell = load_cell(secured_config(tmp, certs["own"], free_port()))
    rig = SecuredCell(cell, tmp)
    try:
        yield rig
    finally:
        rig.close()


def _reference(k: int, start: np.ndarray) -> dict:
    """An attacker's k-th joint reference: ``MOVE`` from ``start``."""
    return {"seq": k, "state_seq": -1, "joints": (start + MOVE).tolist(), "gripper": 0.0}


def _tls(ca: Path, name: str | None) -> dict:
    settings = {"root_ca_certificate": str(ca / "ca.pem"), "verify_name_on_connect": False}
    if name is not None:
        settings.update(connect_certificate=str(ca / f"{name}.pem"),
                        connect_private_key=str(ca / f"{name}.key"),
                        listen_certificate=str(ca / f"{name}.pem"),
                        listen_private_key=str(ca / f"{name}.key"), enable_mtls=True)
    return settings


def test_the_secured_example_is_the_task1_cell_but_for_its_bus():
    secured, task1 = (yaml.safe_load(p.read_text()) for p in (SECURED, TASK1))
    assert secured.pop("bus")["tls"] and task1.pop("bus")
    assert secured == task1


def test_every_peer_listens_on_loopback_tls_only(rig):
    assert len(rig.ports) == 5, rig.ports      # kernel, driver, recorder, two clients
    assert {a for a, _ in rig.ports} == {"127.0.0.1"}
    assert int(rig.cell.bus.listen[0].rsplit(":", 1)[1]) in {p for _, p in rig.ports}
    sessions = (rig.kernel_session, rig.driver_session, rig.recorder_session, rig.alice.session)
    for session in sessions:
        assert {str(link.src).split("/")[0] for link in session.info.links()} == {"tls"}


def test_authorised_peers_work(rig):
    refs = rig.node.references
    got, written = rig.kernel.driver.received, rig.recorder.written
    deadline = time.monotonic() + 5   # 100 cycles: 0.1 s at 1 kHz, more on a busy machine
    while time.monotonic() < deadline and min(rig.kernel.driver.received - got,
                                              rig.recorder.written - written) < 100:
        time.sleep(0.05)
    assert rig.kernel.driver.received - got >= 100          # the driver's state reaches the kernel
    assert rig.recorder.written - written >= 100            # and the recorder
    target = rig.cell.robot.home + np.array([0.1, 0, 0, 0, 0, 0, 0])
    for _ in range(300):                                    # the kernel's references reach the arm
        rig.kernel.driver.command(target, rig.cell.robot.gripper_max)
        rig.kernel.driver.step(1)
    time.sleep(0.1)                                         # the last one is on its way
    assert rig.node.references - refs == 300
    assert abs(rig.joints()[0] - target[0]) < 1e-2
    status = rig.alice.status()
    assert status["driver"] == "alive" and status["kernel"] == "idle"
    rig.alice.command("pause", "test")
    assert wait_event(rig.alice, "paused", operator="alice")["reason"] == "test"
    rig.bob.command("resume")
    assert wait_event(rig.alice, "resumed")["operator"] == "bob"
    rig.alice.command("stop", "test")                       # reaches the driver directly
    assert wait_event(rig.alice, "driver_held")["reason"] == "test"
    rig.bob.command("resume")
    wait_event(rig.alice, "driver_released")
    holders = {link.auth_identifier for link in rig.driver_session.info.links()}
    assert holders == {"kernel.scrabble-task1", "recorder.scrabble-task1", "alice", "bob"}


@pytest.mark.parametrize("who", ["no TLS", "no certificate", "another CA", "a stranger"])
def test_an_unauthenticated_peer_gets_neither_state_nor_control_on_any_port(rig, certs, who):
    tls = {"no TLS": None, "no certificate": _tls(certs["own"], None),
           "another CA": _tls(certs["other"], "kernel.scrabble-task1"),
           "a stranger": _tls(certs["own"], STRANGER)}[who]
    states: list[int] = []
    attackers = [zenoh.open(attacker_config(port, tls)) for _, port in sorted(rig.ports)]
    try:
        for a in attackers:
            a.declare_subscriber(rig.keys.state, lambda sample: states.append(1))
        refs, start = rig.node.references, rig.joints()
        deadline, k = time.monotonic() + ATTACK_S, 0
        while time.monotonic() < deadline:
            reference = _reference(k, start)
            for a in attackers:
                a.put(rig.keys.cmd("joints"), json.dumps(reference))
            k += 1
            time.sleep(0.005)
        time.sleep(0.2)
        linked = [len(a.info.links()) for a in attackers]
    finally:
        for a in attackers:
            a.close()
    assert not states, f"{who}: {len(states)} states received"
    assert rig.node.references == refs, f"{who}: a reference reached the driver"
    assert np.abs(rig.joints() - start).max() < 1e-3
    if who != "a stranger":                # it cannot even connect
        assert linked == [0] * len(attackers), (who, linked)


def test_an_operator_certificate_cannot_move_the_arm(rig):
    refs, start = rig.node.references, rig.joints()
    for k in range(200):
        reference = _reference(k, start)
        rig.alice.session.put(rig.keys.cmd("joints"), json.dumps(reference))
        time.sleep(0.005)
    time.sleep(0.2)
    assert rig.node.references == refs
    assert np.abs(rig.joints() - start).max() < 1e-3


def test_a_command_is_bound_to_the_certificate_it_came_from(rig):
    pub = rig.alice.session.declare_publisher(rig.keys.cmd("pause"))
    try:
        pub.put(json.dumps({"operator": "bob"}), source_info=zenoh.SourceInfo(pub.id, 1))
        error = wait_event(rig.alice, "error", key=rig.keys.cmd("pause"))
        assert error["operator"] == "bob" and "(alice)" in error["reason"]
        pub.put(json.dumps({"operator": "alice"}))                # no source named: not bound
        assert "none known" in wait_event(rig.alice, "error", key=rig.keys.cmd("pause"))["reason"]
    finally:
        pub.undeclare()
    for action in ("pause", "resume"):   # a one-shot client's, taken after its link has closed
        assert main(["remote", str(rig.cell.path), action, "--operator", "bob"]) == 0
        assert wait_event(rig.alice, f"{action}d")["operator"] == "bob"


def test_secured_config_errors_name_file_field_and_value(tmp_path, certs):
    raw = yaml.safe_load(SECURED.read_text())
    cases = [(("listen", ["tcp/127.0.0.1:7447"]), "/bus/listen/0", "tcp/127.0.0.1:7447"),
             (("peer_listen", ["tls/127.0.0.1:0", "tcp/0.0.0.0:0"]), "/bus/peer_listen/1",
              "tcp/0.0.0.0:0"),
             (("operators", []), "/bus/operators", []),
             (("tls", {"certs": "x", "identities": {"driver": "operator"}}),
              "/bus/tls/identities/driver", "operator")]
    for (key, value), field, shown in cases:
        bad = {**raw, "bus": {**raw["bus"], key: value}}
        (tmp_path / "bad.yaml").write_text(yaml.safe_dump(bad))
        with pytest.raises(SkillcellError) as e:
            load_cell(tmp_path / "bad.yaml")
        assert e.value.field == field and e.value.value == shown and "bad.yaml" in str(e.value)
    cell = load_cell(secured_config(tmp_path, tmp_path / "none", free_port()))
    with pytest.raises(SkillcellError, match="skillcell certs") as e:
        open_session(cell, "driver")
    assert e.value.field == "/bus/tls/certs"
    with pytest.raises(SkillcellError, match="not one of the cell's operators"):
        Remote(cell, operator=STRANGER)


def test_certs_writes_a_ca_and_a_certificate_per_identity(tmp_path, capsys):
    out = tmp_path / "certs"
    assert main(["certs", str(SECURED), "--out", str(out), "--host", "10.0.0.5"]) == 0
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    names = [f"{role}.scrabble-task1" for role in ("kernel", "driver", "recorder")] + ["operator"]
    for name in names:
        cert = x509.load_pem_x509_certificate((out / f"{name}.pem").read_bytes())
        cert.verify_directly_issued_by(ca)
        assert cert.subject.rfc4514_string() == f"CN={name}"
        hosts = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "10.0.0.5" in {str(ip) for ip in hosts.get_values_for_type(x509.IPAddress)}
    keys = sorted(out.glob("*.key"))
    assert len(keys) == len(names) + 1                       # and the CA's
    assert all(stat.S_IMODE(k.stat().st_mode) == 0o600 for k in keys)
    written = (out / "operator.pem").read_bytes()
    assert main(["certs", str(SECURED), "--out", str(out)]) == 0     # again: kept, not replaced
    assert (out / "operator.pem").read_bytes() == written and "kept" in capsys.readouterr().out
    assert main(["certs", str(TASK1)]) == 2                  # not secured


def test_a_cell_that_is_not_secured_listens_on_loopback_and_checks_its_operators(tmp_path):
    raw = yaml.safe_load(TASK1.read_text())
    raw["bus"].update(listen=[f"tcp/127.0.0.1:{free_port()}"], operators=["alice"])
    (tmp_path / "cell.yaml").write_text(yaml.safe_dump(raw))
    cell = load_cell(tmp_path / "cell.yaml")
    before = listening()
    with open_session(cell, "kernel") as session:
        kernel = Kernel(cell, session, GTN(cell, [], [], {}), {})
        alice, intruder = Remote(cell), Remote(cell, operator=STRANGER)
        try:
            assert {a for a, _ in listening() - before} == {"127.0.0.1"}
            alice.wait_for_kernel()
            intruder.command("pause")
            error = wait_event(alice, "error", key=alice.keys.cmd("pause"))
            assert error["operator"] == STRANGER and "may not command" in error["reason"]
            alice.session.put(alice.keys.cmd("stop"), b"{}")
            assert "must name its operator" in wait_event(alice, "error")["reason"]
            alice.command("pause")
            assert wait_event(alice, "paused")["operator"] == "alice"
            assert kernel.status()["kernel"] == "idle"
        finally:
            intruder.close()
            alice.close()
            kernel.close()
