"""A secured cell (``bus.tls`` in the cell config): every peer authenticated by mutual TLS and
zenoh access control by certificate common name, the same rules in every session.

A role's rights are what it may send (what the other peers take in from it); what a peer sends
is allowed to any identity of the cell, so a peer outside the cell (a certificate of the cell's
CA under another name) is sent nothing and nothing it sends is taken. Zenoh checks every message
at every peer it reaches; the kernel then binds an operator's command to the certificate of the
session it names as its source (:class:`CertifiedSources`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import zenoh

from skillcell.bus.keys import Keys
from skillcell.config import Cell
from skillcell.errors import SkillcellError

ROLES = ("kernel", "driver", "client", "recorder")
MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
            "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")
MAX_SOURCES = 4096   # sessions whose certificate is remembered
DEMO_EVENTS = ("started", "recorded", "discarded", "error")   # a demonstration recorder's
LIVELINESS = {"declare_liveliness_subscriber": ["alive/**"], "liveliness_query": ["alive/**"]}
RIGHTS: dict[str, dict[str, list[str]]] = {   # role -> message -> keys under the cell's prefix
    "kernel": {"put": ["cmd/joints", "events/**", "explain"], "declare_subscriber": ["**"],
               "declare_queryable": ["status", "plan"], "reply": ["status", "plan", "alive/**"],
               "liveliness_token": ["alive/kernel"], **LIVELINESS},
    "driver": {"put": ["state/observed", "events/**"], "declare_subscriber": ["cmd/**"],
               "reply": ["alive/**"], "liveliness_token": ["alive/driver/*/*"], **LIVELINESS},
    "client": {"put": ["cmd/goal", "cmd/stop", "cmd/pause", "cmd/resume", "cmd/teleop",
                       "cmd/demo"],
               "query": ["status", "plan"],
               "declare_subscriber": ["events/**", "explain", "state/observed"], **LIVELINESS},
    "recorder": {"declare_subscriber": ["**"],
                 "put": [f"events/demo_{kind}" for kind in DEMO_EVENTS], **LIVELINESS},
}


def identity(cell: Cell, role: str, operator: str | None = None) -> str:
    """The common name of ``role``'s certificate (``client``: the operator's)."""
    assert cell.bus.tls is not None
    if role != "client":
        return cell.bus.tls.identities[role]
    name = operator or cell.bus.operators[0]
    if name not in cell.bus.operators:
        raise SkillcellError(f"operator {name!r} is not one of the cell's operators "
                             f"({', '.join(cell.bus.operators)})", path=cell.path,
                             field="/bus/operators", value=name)
    return name


def certificate(cell: Cell, name: str) -> tuple[Path, Path]:
    """The certificate and key of identity ``name``; a clear error if they were not made."""
    assert cell.bus.tls is not None
    pair = (cell.bus.tls.certs / f"{name}.pem", cell.bus.tls.certs / f"{name}.key")
    for path in (cell.bus.tls.certs / "ca.pem", *pair):
        if not path.is_file():
            raise SkillcellError(f"no {path.name} in {cell.bus.tls.certs}: make the cell's "
                                 f"certificates with `skillcell certs {cell.path}`",
                                 path=cell.path, field="/bus/tls/certs", value=str(path))
    return pair


def tls_settings(cell: Cell, name: str) -> dict[str, Any]:
    """Zenoh's ``transport/link/tls`` for a peer holding identity ``name``'s certificate."""
    assert cell.bus.tls is not None
    cert, key = (str(p) for p in certificate(cell, name))
    return {"root_ca_certificate": str(cell.bus.tls.certs / "ca.pem"), "enable_mtls": True,
            "listen_certificate": cert, "listen_private_key": key,
            "connect_certificate": cert, "connect_private_key": key,
            "verify_name_on_connect": cell.bus.tls.verify_name}


def role_identities(cell: Cell) -> dict[str, list[str]]:
    """Role -> the common names that hold it."""
    assert cell.bus.tls is not None
    ids = cell.bus.tls.identities
    return {"kernel": [ids["kernel"]], "driver": [ids["driver"]],
            "client": list(cell.bus.operators), "recorder": [ids["recorder"]]}


def access_control(cell: Cell) -> dict[str, Any]:
    """Zenoh's ``access_control`` of a secured cell: deny by default, each role's rights."""
    prefix = Keys(cell.name).prefix
    holders = role_identities(cell)
    rules = [{"id": "to-the-cell", "flows": ["egress"], "permission": "allow",
              "messages": list(MESSAGES), "key_exprs": [f"{prefix}/**"]}]
    everyone = sorted({name for names in holders.values() for name in names})
    subjects = [{"id": "the-cell", "cert_common_names": everyone}]
    policies = [{"rules": ["to-the-cell"], "subjects": ["the-cell"]}]
    for role, rights in RIGHTS.items():
        ids = []
        for message, keys in rights.items():
            ids.append(f"{role}-{message}")
            rules.append({"id": ids[-1], "flows": ["ingress"], "permission": "allow",
                          "messages": [message], "key_exprs": [f"{prefix}/{k}" for k in keys]})
        subjects.append({"id": role, "cert_common_names": holders[role]})
        policies.append({"rules": ids, "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


class CertifiedSources:
    """The common names of the certificates of the sessions ``session`` has had TLS links to,
    by session id, recorded as each link opens: a one-shot client's command can be taken after
    its link has closed. The newest ``MAX_SOURCES`` are kept."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._names: dict[str, str] = {}
        self._listener = session.info.declare_link_events_listener(self._on_link, history=True)

    def _on_link(self, event: zenoh.LinkEvent) -> None:
        if event.kind == zenoh.SampleKind.PUT and event.link.auth_identifier:
            self._names[str(event.link.zid)] = event.link.auth_identifier
            while len(self._names) > MAX_SOURCES:
                del self._names[next(iter(self._names))]

    def of(self, sample: zenoh.Sample) -> str | None:
        """The common name of the session ``sample`` names as its source; ``None`` if it names
        none or this session has had no TLS link to it."""
        if sample.source_info is None:
            return None
        zid = str(sample.source_info.source_id.zid)
        if zid not in self._names:   # a link whose event is still on its way
            for link in self.session.info.links():
                if str(link.zid) == zid and link.auth_identifier:
                    return link.auth_identifier
        return self._names.get(zid)

    def close(self) -> None:
        self._listener.undeclare()
