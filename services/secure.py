"""The secured deployment: TLS with mutual authentication, and the router's access control generated from the graph.

Zenoh enforces access control in each instance, on the messages crossing
that instance's own links. A router's rules therefore see only traffic that
goes through the router: two peers that have learnt each other's locators
(gossip) link directly and the router never sees what they exchange. In the
secure profile every process is a *client* of one router (no listener of
its own, so nothing can link to it), every link is TLS, the router accepts
only certificates signed by the deployment's CA (mutual TLS), and its
access control denies by default and allows each certificate common name
exactly its flows:

* ``ingress put`` on the keys the identity produces (a forged command from
  another identity never enters the router);
* ``ingress declare_subscriber`` on the key expressions it subscribes to,
  and ``egress put`` on the same (it receives nothing else);
* ``egress declare_subscriber`` of every subscription that intersects what
  it produces (``<ns>/**`` of the recorder included): a Zenoh publisher
  sends only once it has heard of a subscriber, and the router's rule must
  include the whole declared expression;
* the last-sample caches of :mod:`services.runtime.zenoh_bus` (Zenoh's
  advanced pub/sub, under each key's ``<key>/@adv/**``), which let a
  restarted service get the tick the sim waits on: a publisher declares
  its cache's queryable and liveliness token under its own keys, hears the
  history queries of the subscriptions it hears of, and replies only on
  its own keys; a subscriber queries and watches for publishers only under
  its own subscriptions and receives their tokens and replies there.

The flows come from the graph (:mod:`services.graph`: each core's input
slots and output topics) and the key registry (:mod:`schemas.topics`),
plus the few sessions outside the graph: the sim waiting for every
service's first health message, the recorder, the launcher (its collector,
the health it reads and the supervisor events it publishes) and a ground
viewer. Certificates are made with the ``openssl`` command line;
an identity is ``<service>.<vehicle>`` for a vehicle's service and the bare
name otherwise (``sim``, ``recorder``, ``launcher``, ``viewer``, ``router``).
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
import secrets
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from uav_aca.schemas import Scenario, all_keys, key, pattern, wildcard
from uav_aca.services.graph import PER_VEHICLE, WORLD, equipped, instances, make_core
from uav_aca.services.simulate import Collector

ROUTER, LAUNCHER, RECORDER, VIEWER = "router", "launcher", "recorder", "viewer"
CA = "ca"
ROUTER_NAMES = ("localhost", "127.0.0.1")
"""Names the router's certificate is always valid for (clients check the name they connect to)."""
CA_DAYS, LEAF_DAYS = 3650, 825
PLAIN_ROUTER = Path(__file__).resolve().parents[1] / "deploy" / "zenoh" / "router.json5"
"""The plain router's config, whose QoS rules (what leaves by the radio may be dropped) the secured one keeps."""
_NAME = re.compile(r"[A-Za-z0-9_.-]+")


def identity(service: str, vehicle: str = WORLD) -> str:
    """The certificate common name of ``service`` (of ``vehicle``): ``avoidance.uav2``, ``sim``."""
    return service if vehicle == WORLD else f"{service}.{vehicle}"


def identities(vehicles: list[str]) -> list[str]:
    """Every identity of a deployment whose equipped vehicles are ``vehicles``, in a fixed order."""
    return ([ROUTER, identity("sim"), RECORDER, LAUNCHER, VIEWER]
            + [identity(s, v) for v in vehicles for s in PER_VEHICLE])


# -- certificates --------------------------------------------------------------
@dataclass(frozen=True)
class Credentials:
    """Where the CA certificate and one identity's certificate and key are."""

    ca: Path
    cert: Path
    key: Path


def credentials(certs: Path, name: str) -> Credentials:
    """The deterministic file names of ``name`` in ``certs``: ``<name>.pem``, ``<name>.key``, beside ``ca.pem``."""
    certs = Path(certs).resolve()
    return Credentials(certs / f"{CA}.pem", certs / f"{name}.pem", certs / f"{name}.key")


def _check_name(name: str) -> None:
    if not _NAME.fullmatch(name):
        raise ValueError(f"identity {name!r} cannot be a certificate common name (letters, digits, '_', '.', '-')")


def _alt_name(host: str) -> str:
    try:
        return f"IP:{ipaddress.ip_address(host)}"
    except ValueError:
        return f"DNS:{host}"


def _openssl(*args: str, stdin: bytes | None = None) -> bytes:
    """One openssl run, private files created 0600 (umask 077)."""
    try:
        done = subprocess.run(["openssl", *args], input=stdin, capture_output=True, umask=0o077, check=False)
    except FileNotFoundError:
        raise RuntimeError("the openssl command is needed to make certificates") from None
    if done.returncode != 0:
        raise RuntimeError(f"openssl {args[0]} failed: {done.stderr.decode(errors='replace').strip()}")
    return done.stdout


def _extensions(path: Path, name: str, alt_names: list[str]) -> str:
    """An openssl config with the request's subject and the certificate's extensions (no system openssl.cnf)."""
    san = ",".join(_alt_name(n) for n in alt_names)
    path.write_text("[req]\nprompt = no\ndistinguished_name = dn\n"
                    f"[dn]\nCN = {name}\n"
                    "[ca]\nbasicConstraints = critical, CA:TRUE\nkeyUsage = critical, keyCertSign, cRLSign\n"
                    "subjectKeyIdentifier = hash\n"
                    "[leaf]\nbasicConstraints = critical, CA:FALSE\nkeyUsage = critical, digitalSignature\n"
                    "extendedKeyUsage = serverAuth, clientAuth\n"
                    "subjectKeyIdentifier = hash\nauthorityKeyIdentifier = keyid\n"
                    + (f"subjectAltName = {san}\n" if san else ""))
    return str(path)


def make_certs(certs: str | os.PathLike, names: list[str], router_names: tuple[str, ...] | list[str] = ()) -> list[Path]:
    """A development CA (kept if ``certs`` has one) and a fresh ECDSA P-256 certificate + key per name.

    The common name is the identity; the router's certificate is also valid
    for ``router_names`` (hosts and addresses clients reach it by) and
    :data:`ROUTER_NAMES`. Private keys are 0600. Returns the files written.
    """
    router_names = list(dict.fromkeys([*router_names, *ROUTER_NAMES]))
    certs = Path(certs)
    certs.mkdir(parents=True, exist_ok=True)
    for name in names:
        _check_name(name)
    ca = credentials(certs, CA)
    written = []
    newkey = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    with tempfile.TemporaryDirectory() as tmp:
        if not (ca.cert.exists() and ca.key.exists()):
            cnf = _extensions(Path(tmp) / "ca.cnf", "aca development CA", [])
            _openssl("req", "-x509", "-new", *newkey, "-keyout", str(ca.key), "-out", str(ca.cert), "-days",
                     str(CA_DAYS), "-config", cnf, "-extensions", "ca")
            written += [ca.cert, ca.key]
        for name in names:
            leaf = credentials(certs, name)
            cnf = _extensions(Path(tmp) / f"{name}.cnf", name, router_names if name == ROUTER else [])
            csr = _openssl("req", "-new", *newkey, "-keyout", str(leaf.key), "-config", cnf)
            _openssl("x509", "-req", "-CA", str(ca.cert), "-CAkey", str(ca.key), "-set_serial",
                     str(secrets.randbits(63)), "-days", str(LEAF_DAYS), "-extfile", cnf, "-extensions", "leaf",
                     "-out", str(leaf.cert), stdin=csr)
            written += [leaf.cert, leaf.key]
    for path in written:
        path.chmod(0o600 if path.suffix == ".key" else 0o644)
    return written


# -- flows and access control ----------------------------------------------------
@dataclass
class Flows:
    """What one identity may put, and the key expressions it may subscribe to."""

    publishes: set[str] = field(default_factory=set)
    subscribes: set[str] = field(default_factory=set)


def flows(scenario: Scenario, namespace: str) -> dict[str, Flows]:
    """Every identity's flows, from the graph of ``scenario`` and the key registry."""
    vehicles = [v.id for v in scenario.vehicles]
    out: dict[str, Flows] = {}
    for service, vehicle in instances(scenario):
        core = make_core(service, scenario, vehicle)
        produced_for = vehicles if vehicle == WORLD else [vehicle]  # the sim makes every vehicle's truth
        out[identity(service, vehicle)] = Flows(
            publishes={pattern(t, v, namespace) for t in core.outputs for v in produced_for}
            | {key("health", vehicle, namespace, service=service)},
            subscribes={key(s.topic, s.vehicle, namespace) for s in core.inputs})
    out[identity("sim")].subscribes.add(wildcard("health", namespace))  # it starts once every service is up
    out[RECORDER] = Flows(publishes={key("health", WORLD, namespace, service=RECORDER)},
                          subscribes={all_keys(namespace)})
    supervised = [*instances(scenario), (ROUTER, WORLD), (RECORDER, WORLD)]  # what `aca up` starts and watches
    out[LAUNCHER] = Flows(publishes={key("supervisor", v, namespace, service=s) for s, v in supervised},
                          subscribes={wildcard(t, namespace) for t in [*Collector.KINDS, "health"]})
    out[VIEWER] = Flows(subscribes={all_keys(namespace)})
    return out


def cache_keys(exprs: set[str]) -> set[str]:
    """The advanced pub/sub keys under ``exprs``: caches, liveliness tokens and history queries (``<e>/@adv/**``).

    Zenoh 1.x puts them after the key: a publisher's cache queryable and
    token on ``<key>/@adv/pub/<zid>/<eid>/_``, a subscriber's history query
    on ``<expr>/@adv/**`` and its liveliness subscriber on
    ``<expr>/@adv/pub/**``; the cache replies on the sample's own key.
    """
    return {f"{e}/@adv/**" for e in exprs}


def access_control(scenario: Scenario, namespace: str) -> dict:
    """The router's ``access_control`` section: deny by default, each identity exactly its flows."""
    every = flows(scenario, namespace)
    subscriptions = {e: zenoh.KeyExpr(e) for f in every.values() for e in f.subscribes}
    rules, subjects, policies = [], [], []
    for name, f in every.items():
        produced = [zenoh.KeyExpr(k) for k in f.publishes]
        heard = {e for e, ke in subscriptions.items() if any(ke.intersects(p) for p in produced)}
        mine = []
        for what, messages, flow, keys in (
                ("publishes, live and from its cache", ["put", "reply"], "ingress", f.publishes),
                ("subscribes", ["declare_subscriber"], "ingress", f.subscribes),
                ("receives, live and from caches", ["put", "reply"], "egress", f.subscribes),
                ("hears of its subscribers", ["declare_subscriber"], "egress", heard),
                ("declares its caches", ["declare_queryable", "liveliness_token"], "ingress",
                 cache_keys(f.publishes)),
                ("hears its subscribers' history queries", ["query"], "egress", cache_keys(heard)),
                ("asks for history", ["query", "declare_liveliness_subscriber"], "ingress",
                 cache_keys(f.subscribes)),
                ("hears of publishers' caches", ["liveliness_token"], "egress", cache_keys(f.subscribes))):
            if keys:
                mine.append(f"{name} {what}")
                rules.append({"id": mine[-1], "permission": "allow", "flows": [flow], "messages": messages,
                              "key_exprs": sorted(keys)})
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": name, "rules": mine, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# -- Zenoh configs -----------------------------------------------------------------
def _tls(creds: Credentials, side: str) -> dict:
    return {"root_ca_certificate": str(creds.ca), f"{side}_certificate": str(creds.cert),
            f"{side}_private_key": str(creds.key)}


def _set_only(value):
    """``value`` without the unset (null) entries Zenoh fills in when it reads a config back."""
    if isinstance(value, dict):
        return {k: _set_only(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_set_only(v) for v in value]
    return value


def router_config(certs: Path, scenario: Scenario, namespace: str, listen: list[str] | None = None) -> dict:
    """The router's config: TLS only, client certificates required, the generated access control, and the
    plain router's QoS rules (deploy/hosts.md: the radio interface they name)."""
    config = {"mode": "router",
              "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
              "transport": {"link": {"protocols": ["tls"],
                                     "tls": {**_tls(credentials(certs, ROUTER), "listen"), "enable_mtls": True}}},
              "access_control": access_control(scenario, namespace),
              "qos": _set_only(json.loads(zenoh.Config.from_file(str(PLAIN_ROUTER)).get_json("qos")))}
    if listen is not None:
        config["listen"] = {"endpoints": listen}
    return config


def client_config(certs: Path, name: str, connect: list[str] | None = None) -> dict:
    """A client of the router, over TLS, presenting ``name``'s certificate."""
    config = {"mode": "client",
              "scouting": {"multicast": {"enabled": False}},
              "transport": {"link": {"protocols": ["tls"],
                                     "tls": {**_tls(credentials(certs, name), "connect"), "enable_mtls": True}}}}
    if connect is not None:
        config["connect"] = {"endpoints": connect}
    return config


def _json(value, indent: str = "") -> str:
    """JSON with one member per line and short values (scalars, lists of scalars) inline: a readable config."""
    inner = indent + "  "
    if isinstance(value, dict):
        return "{\n" + "".join(f"{inner}{json.dumps(k)}: {_json(v, inner)},\n" for k, v in value.items()) + indent + "}"
    if isinstance(value, list) and any(isinstance(v, (dict, list)) for v in value):
        return "[\n" + "".join(f"{inner}{_json(v, inner)},\n" for v in value) + indent + "]"
    return json.dumps(value)


def render(config: dict, comment: str) -> str:
    """``config`` as JSON5 text (trailing commas are JSON5) after a leading comment."""
    return "".join(f"// {line}\n" for line in comment.splitlines()) + _json(config) + "\n"


def write_config(path: Path, config: dict, comment: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render(config, comment))
    return path


ROUTER_COMMENT = ("The secured Zenoh router: `aca router --zenoh {path}`. Written by `aca certs` from the graph of\n"
                  "scenario {scenario!r}, namespace {namespace!r}: TLS only, client certificates signed by the CA\n"
                  "required, and each certificate common name allowed exactly its flows (default deny).")
CLIENT_COMMENT = ("A {name!r} session, client of the secured router over TLS with its own certificate:\n"
                  "`aca service ... --zenoh {path}` (a command-line --connect replaces the endpoint).")


def router_file(certs: str | os.PathLike, scenario: Scenario, namespace: str, listen: list[str]) -> tuple[Path, str]:
    """Where ``aca certs`` writes the router's config in ``certs``, and its text."""
    path = Path(certs).resolve() / f"{ROUTER}.json5"
    comment = ROUTER_COMMENT.format(path=path, scenario=scenario.name, namespace=namespace)
    return path, render(router_config(Path(certs), scenario, namespace, listen), comment)


def write_bundle(certs: str | os.PathLike, scenario: Scenario, namespace: str, listen: list[str],
                 connect: list[str]) -> list[Path]:
    """The router's config and one client config per identity, beside the certificates in ``certs``."""
    certs = Path(certs)
    router, text = router_file(certs, scenario, namespace, listen)
    router.write_text(text)
    written = [router]
    for name in [n for n in identities(equipped(scenario)) if n != ROUTER]:
        path = certs / f"{name}.json5"
        written.append(write_config(path, client_config(certs, name, connect),
                                    CLIENT_COMMENT.format(name=name, path=path)))
    return written


@dataclass(frozen=True)
class SecureRun:
    """The secure profile of one ``aca up``: the certificates and the configs written for this run.

    The configs name no endpoint: the launcher gives the router its
    ``--listen`` and every client its ``--connect``, as in the plain run.
    """

    certs: Path
    configs: Path

    @classmethod
    def prepare(cls, scenario: Scenario, namespace: str, run_dir: Path, certs: Path | None = None) -> SecureRun:
        """Certificates (made in ``run_dir/certs`` unless given) and the run's configs in ``run_dir/zenoh``."""
        names = identities(equipped(scenario))
        if certs is None:
            certs = Path(run_dir) / "certs"
            make_certs(certs, names)
        missing = [str(p) for n in names for p in (credentials(certs, n).cert, credentials(certs, n).key)
                   if not p.exists()]
        if missing or not credentials(certs, CA).cert.exists():
            raise FileNotFoundError(f"certificates missing in {certs} ({', '.join(missing) or 'ca.pem'}): "
                                    f"make them with `aca certs {certs} --scenario ...`")
        run = cls(Path(certs).resolve(), Path(run_dir).resolve() / "zenoh")
        write_config(run.router, router_config(run.certs, scenario, namespace), f"router of namespace {namespace!r}")
        for name in [n for n in names if n != ROUTER]:
            write_config(run.client(name), client_config(run.certs, name), f"{name!r}, a client of the router")
        return run

    @property
    def router(self) -> Path:
        return self.configs / f"{ROUTER}.json5"

    def client(self, name: str) -> Path:
        return self.configs / f"{name}.json5"
