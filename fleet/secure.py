"""A fleet across hosts, and only those who belong: certificates, TLS settings, the ACL.

- ``make_certs``: a fleet CA and, per role, a key and a certificate whose common name is
  the role's id (``netem``, ``recorder``, ``viewer``, a vehicle id, and one router per host,
  ``router-<host>``). Zenoh's access control matches a TLS peer by that name.
- ``TlsFiles``: the three files a process needs (the CA, its certificate, its key) found
  in a certificate folder by id; every command takes ``--tls DIR``.
- ``acl``: the routers' access-control config, default deny: a vehicle may publish only
  its own keys and receive only its own deliveries, the fleet's clock and topology;
  netem publishes deliveries, events, topology, progress and the clock; the recorder and
  the viewer subscribe (and say they are alive and how they are). A router routes for the
  other hosts' routers (``router-<host>``) and for nobody presenting its own name.

Name verification is off: fleet hosts are reached by address (a lab network, a
container network), and the identity that matters is the certificate's common name,
checked by the router's ACL, under a CA only this fleet's owner holds.
"""

from __future__ import annotations

import datetime as dt
import os
import re
from dataclasses import dataclass
from pathlib import Path

from shoal.keys import ID_RE, Keys

CA_NAME = "ca"
ROUTER = "router"
SERVICE_ROLES = ("netem", "recorder", "viewer", ROUTER, "launcher", "channel")


class CertError(ValueError):
    """Missing or unusable TLS files: user input (exit 2)."""


@dataclass(frozen=True)
class TlsFiles:
    ca: Path
    cert: Path
    key: Path

    @classmethod
    def in_dir(cls, folder: str | Path, ident: str) -> TlsFiles:
        d = Path(folder)
        files = cls(d / f"{CA_NAME}.crt", d / f"{ident}.crt", d / f"{ident}.key")
        for what, path in (("the fleet CA", files.ca), (f"{ident}'s certificate", files.cert),
                           (f"{ident}'s key", files.key)):
            if not path.is_file():
                raise CertError(f"--tls {folder}: no {path.name} ({what}); make them with "
                                f"`shoal certs --out {folder} {ident} ...`")
        return files

    def zenoh_settings(self) -> dict[str, object]:
        """``transport/link/tls`` and the protocols allowed: TLS only, mutual."""
        return {
            "transport/link/protocols": ["tls"],
            "transport/link/tls/root_ca_certificate": str(self.ca),
            "transport/link/tls/listen_private_key": str(self.key),
            "transport/link/tls/listen_certificate": str(self.cert),
            "transport/link/tls/connect_private_key": str(self.key),
            "transport/link/tls/connect_certificate": str(self.cert),
            "transport/link/tls/enable_mtls": True,
            "transport/link/tls/verify_name_on_connect": False,
        }


def _crypto():
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import NameOID
    except ImportError:
        raise CertError("shoal certs needs the 'cryptography' package: pip install 'shoal[secure]'") from None
    return x509, hashes, serialization, ec, NameOID


HOST_RE = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


def check_role_id(ident: str) -> str:
    if ident in SERVICE_ROLES or ID_RE.match(ident):
        return ident
    if ident.startswith(f"{ROUTER}-") and HOST_RE.match(ident[len(ROUTER) + 1:]):
        return ident                   # a host's router: router-<host>
    raise CertError(f"role {ident!r}: a vehicle id (1-8 of A-Za-z0-9_-), router-<host> or one of "
                    f"{', '.join(SERVICE_ROLES)}")


def check_host(host: str) -> str:
    if not HOST_RE.match(host):
        raise CertError(f"host {host!r}: 1-32 characters of A-Za-z0-9_-")
    return host


def make_certs(out: str | Path, fleet: str, roles: list[str], days: int = 365) -> list[Path]:
    """The fleet CA (made once, reused when ``out`` has it) and a key and certificate per
    role. Returns the files written. Keys are 0600."""
    x509, hashes, serialization, ec, NameOID = _crypto()
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC)
    written: list[Path] = []

    def save_key(path: Path, key) -> None:
        data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        written.append(path)

    def save_cert(path: Path, cert) -> None:
        path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        written.append(path)

    ca_key_path, ca_path = d / f"{CA_NAME}.key", d / f"{CA_NAME}.crt"
    if ca_key_path.exists() and ca_path.exists():
        ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), None)
        ca = x509.load_pem_x509_certificate(ca_path.read_bytes())
        if ca.subject.get_attributes_for_oid(NameOID.ORGANIZATION_NAME)[0].value != f"shoal fleet {fleet}":
            raise CertError(f"{ca_path} is the CA of another fleet; use another --out")
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"shoal fleet {fleet}"),
                          x509.NameAttribute(NameOID.COMMON_NAME, f"shoal {fleet} CA")])
        ca = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(ca_key.public_key())
              .serial_number(x509.random_serial_number()).not_valid_before(now - dt.timedelta(minutes=5))
              .not_valid_after(now + dt.timedelta(days=days))
              .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
              .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                           content_commitment=False, key_encipherment=False,
                                           data_encipherment=False, key_agreement=False,
                                           encipher_only=False, decipher_only=False), critical=True)
              .sign(ca_key, hashes.SHA256()))
        save_key(ca_key_path, ca_key)
        save_cert(ca_path, ca)
    for role in roles:
        check_role_id(role)
        key = ec.generate_private_key(ec.SECP256R1())
        subject = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"shoal fleet {fleet}"),
                             x509.NameAttribute(NameOID.COMMON_NAME, role)])
        cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - dt.timedelta(minutes=5))
                .not_valid_after(now + dt.timedelta(days=days))
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.SubjectAlternativeName([x509.DNSName(role)]), critical=False)
                .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH,
                                                      x509.oid.ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .sign(ca_key, hashes.SHA256()))
        save_key(d / f"{role}.key", key)
        save_cert(d / f"{role}.crt", cert)
    return written


# -- the access-control config of a router ------------------------------------------------

ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]


def router_id(host: str | None) -> str:
    """The certificate name of the router of ``host`` (None: the one shared name, ``router``)."""
    return ROUTER if host is None else f"{ROUTER}-{host}"


def acl(fleet: str, vehicles: list[str], *, me: str = ROUTER, peers: list[str] | None = None) -> dict:
    """Default deny. ``vehicles``: the ids a router will let in as vehicles (their
    certificates' common names). ``me``: this router's own certificate name; ``peers``: the
    routers it exchanges with (default: ``router``, the one name every host shares).

    A router identity routes: the routers it names pass everything of the fleet, and
    nothing else. Its own name is none of them: a client presenting this router's
    certificate to it (a stolen key on its host) is no subject at all, so denied."""
    k = Keys(fleet)
    f = f"shoal/{fleet}"
    # Zenoh's advanced publisher and subscriber (``--cache``) talk under each key's ``@adv``
    # chunk, which ``**`` never matches (a verbatim chunk): named apart
    adv = f"{f}/**/@adv/**"
    rules: list[dict] = []
    policies: list[dict] = []
    others = [p for p in (peers if peers is not None else [ROUTER]) if p != me or p == ROUTER]
    subjects: list[dict] = []

    def rule(rid: str, messages: list[str], keys: list[str], flows=("ingress", "egress")) -> str:
        rules.append({"id": rid, "permission": "allow", "flows": list(flows), "messages": messages,
                      "key_exprs": keys})
        return rid

    # routers pass everything of the fleet between them
    if others:
        subjects.append({"id": "routers", "cert_common_names": others})
        policies.append({"rules": [rule("router-all", ALL_MESSAGES, [f"{f}/**", adv])],
                         "subjects": ["routers"]})

    # what every fleet process may do: ask for the clock (netem's answer on the clock key; a
    # restarted netem asks every follower's too) and for the schemas, hear the answers, and
    # learn who subscribes to what (a publisher sends only where a subscriber is declared:
    # without these egress declarations a client's puts stop after the first). Who may
    # *answer* is each role's own: netem on the clock key, a follower on its own
    # ``clock/<id>``, so the key of an answer is who gave it.
    clocks = [k.clock, k.all_clocks]
    netem_answers = [f"{f}/schemas/**", k.scenario]       # the schemas and the resolved scenario
    ask = rule("ask", ["query"], [*clocks, *netem_answers])
    hear = rule("hear-answers", ["reply"], [*clocks, *netem_answers], flows=("egress",))
    seen = rule("declarations", ["declare_subscriber", "declare_queryable", "declare_liveliness_subscriber"],
                [f"{f}/**", adv], flows=("egress",))

    def cache(ident: str, keys: list[str]) -> list[str]:
        """Recovery (``--cache``): a publisher's cache of its own keys, never another's: its
        queryable and its heartbeat under each key's ``@adv``, the queries that reach it there,
        and its replies (the cached messages, on their own keys)."""
        under = [f"{key}/@adv/**" for key in keys]
        return [rule(f"{ident}-cache", ["put", "declare_queryable"], under, flows=("ingress",)),
                rule(f"{ident}-cache-asked", ["query"], under, flows=("egress",)),
                rule(f"{ident}-cache-reply", ["reply"], [*keys, *under], flows=("ingress",))]

    def follower(ident: str) -> str:
        return rule(f"{ident}-clock", ["declare_queryable", "reply"], [k.clock_of(ident)], flows=("ingress",))

    clock = rule("netem-clock", ["declare_queryable", "reply"], [k.clock], flows=("ingress",))
    # netem
    netem_keys = [f"{f}/*/acomms/rx", k.events, k.topology, k.progress, k.netem_stats, k.window]
    subjects.append({"id": "netem", "cert_common_names": ["netem"]})
    policies.append({"subjects": ["netem"], "rules": [
        clock, ask, hear, seen,
        rule("netem-sub", ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
             [f"{f}/**"], flows=("ingress",)),
        rule("netem-hear", ["put"], [f"{f}/**"], flows=("egress",)),
        rule("netem-alive", ["liveliness_token"], [f"{f}/alive/**"]),
        rule("netem-pub", ["put"], netem_keys, flows=("ingress",)),
        *cache("netem", netem_keys),
        rule("netem-schemas", ["declare_queryable", "reply"], netem_answers, flows=("ingress",)),
    ]})
    # observers: the recorder and the viewer hear everything, say they are there and how
    for obs in ("recorder", "viewer"):
        subjects.append({"id": obs, "cert_common_names": [obs]})
        policies.append({"subjects": [obs], "rules": [
            follower(obs), ask, hear, seen,
            rule(f"{obs}-sub", ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
                 [f"{f}/**"], flows=("ingress",)),
            rule(f"{obs}-hear", ["put"], [f"{f}/**"], flows=("egress",)),
            rule(f"{obs}-alive", ["liveliness_token"], [k.alive(obs, obs)]),
            rule(f"{obs}-pub", ["put"], [k.stats(obs), k.done(obs)], flows=("ingress",)),
            *cache(obs, [k.stats(obs), k.done(obs)]),
            # an observer that missed messages asks their publishers' caches (the recorder):
            # it hears their heartbeats, and their replies come on the messages' own keys
            rule(f"{obs}-recover", ["declare_subscriber", "query"], [adv], flows=("ingress",)),
            rule(f"{obs}-heartbeats", ["put"], [adv], flows=("egress",)),
            rule(f"{obs}-recovered", ["reply"], [f"{f}/**", adv], flows=("egress",)),
        ]})
    # shoal channel set: asks netem, hears its answer
    subjects.append({"id": "channel", "cert_common_names": ["channel"]})
    policies.append({"subjects": ["channel"], "rules": [
        ask, hear, seen,
        rule("channel-ask", ["put"], [k.netem_control], flows=("ingress",)),
        *cache("channel", [k.netem_control]),
        rule("channel-sub", ["declare_subscriber"], [k.events], flows=("ingress",)),
        rule("channel-hear", ["put"], [k.events], flows=("egress",)),
    ]})
    # vehicles: their own keys out; their deliveries, the clock, topology, progress, windows in
    for vid in vehicles:
        check_role_id(vid)
        own = [k.nav(vid), k.nav_estimate(vid), k.tx(vid), k.announce(vid), k.stats(vid), k.diverged(vid),
               k.failed(vid), k.done(vid)]
        subjects.append({"id": f"vehicle-{vid}", "cert_common_names": [vid]})
        policies.append({"subjects": [f"vehicle-{vid}"], "rules": [
            follower(vid), ask, hear, seen,
            rule(f"{vid}-pub", ["put"], own, flows=("ingress",)),
            *cache(vid, own),
            rule(f"{vid}-alive", ["liveliness_token"], [k.alive("agent", vid)]),
            rule(f"{vid}-sub", ["declare_subscriber"], [k.rx(vid), k.topology, k.progress, k.window],
                 flows=("ingress",)),
            rule(f"{vid}-hear", ["put"], [k.rx(vid), k.topology, k.progress, k.window], flows=("egress",)),
        ]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
