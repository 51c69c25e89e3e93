"""The secured deployment: certificates, the access control generated from the graph, and the router enforcing it.

Across processes: a secured router (`aca router --zenoh`) on a free
loopback TLS port with the access control of a unique namespace per test,
and client sessions in this process, each closed on the way out; `aca up
--secure` on a short scenario gives the same trajectory as the in-process
run, and a service killed mid-flight is restarted with the history it
needs (the last-sample caches the access control allows).
"""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

import msgspec
import pytest
import zenoh
from mcap.reader import make_reader

from uav_aca.schemas import TOPICS, Health, SupervisorEvent, key, load_scenario
from uav_aca.services.graph import PER_VEHICLE, WORLD
from uav_aca.services.launch import free_port, wait_for_port
from uav_aca.services.report import write_report
from uav_aca.services.runtime.zenoh_bus import ZenohBus, zenoh_config
from uav_aca.services.secure import (
    LAUNCHER,
    RECORDER,
    ROUTER,
    VIEWER,
    access_control,
    client_config,
    credentials,
    identities,
    identity,
    make_certs,
    router_config,
    router_file,
    write_config,
)
from uav_aca.services.simulate import fly
from test_distributed import scenario
from test_supervision import DT_S, assert_flew_safely, victim_pid, wait_until

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "deploy" / "scenarios"
PAPER = load_scenario(SCENARIOS / "paper.toml")


def aca(*args):
    return [sys.executable, "-m", "uav_aca.services.cli", *args]


def namespace():
    return f"test/{uuid.uuid4().hex[:10]}"


def allowed(acl: dict, flow: str, message: str) -> dict[str, set[str]]:
    """Identity -> the key expressions ``acl`` allows it for ``message`` on ``flow``."""
    rules = {r["id"]: r for r in acl["rules"]}
    out = {}
    for policy in acl["policies"]:
        (subject,) = policy["subjects"]
        out[subject] = {k for r in policy["rules"] for k in rules[r]["key_exprs"]
                        if flow in rules[r]["flows"] and message in rules[r]["messages"]}
    return out


def test_access_control_gives_each_key_to_its_producer_and_each_input_to_its_consumers():
    scenario = load_scenario(SCENARIOS / "two_equipped.toml")
    ns = "aca/run1"
    acl = access_control(scenario, ns)
    assert acl["default_permission"] == "deny"
    assert {s["id"]: s["cert_common_names"] for s in acl["subjects"]} == {n: [n] for n in identities(["east", "north"])
                                                                          if n != ROUTER}
    puts, subs = allowed(acl, "ingress", "put"), allowed(acl, "ingress", "declare_subscriber")
    assert allowed(acl, "egress", "put") == subs  # each receives exactly what it subscribes to

    def producers(k):
        return {name for name, keys in puts.items() if k in keys}

    for v in ("east", "north"):
        for topic, service in (("command", "avoidance"), ("detections", "perception"), ("tracks", "estimation"),
                               ("assessment", "conflict"), ("viz_scene", "viz"), ("viz_log", "viz"),
                               ("viz_tf", "viz")):
            assert producers(key(topic, v, ns)) == {identity(service, v)}, topic
        for service in PER_VEHICLE:
            assert producers(key("health", v, ns, service=service)) == {identity(service, v)}
        assert subs[identity("avoidance", v)] == {key(t, v, ns) for t in ("truth", "tracks", "assessment")}
        assert subs[identity("perception", v)] == {key("truth", u, ns) for u in ("east", "north")}
    for v in ("east", "north"):
        assert producers(key("truth", v, ns)) == {identity("sim")}
    assert producers(key("health", WORLD, ns, service="recorder")) == {RECORDER}
    supervised = [(s, v) for v in ("east", "north") for s in PER_VEHICLE] + [(n, WORLD) for n in ("sim", ROUTER, RECORDER)]
    assert puts[LAUNCHER] == {key("supervisor", v, ns, service=s) for s, v in supervised}  # its restart events
    assert puts[VIEWER] == set()
    assert subs[LAUNCHER] == {f"{ns}/*/{t}" for t in ("truth/state", "conflict/assessment", "avoidance/command",
                                                      "health/*")}
    assert subs[identity("sim")] == {key("command", v, ns) for v in ("east", "north")} | {f"{ns}/*/health/*"}
    assert subs[RECORDER] == subs[VIEWER] == {f"{ns}/**"}
    assert all(k.startswith(ns + "/") for keys in (*puts.values(), *subs.values()) for k in keys)


def test_access_control_keeps_each_cache_and_history_query_to_the_identity_s_own_keys():
    scenario = load_scenario(SCENARIOS / "two_equipped.toml")
    ns = "aca/run1"
    acl = access_control(scenario, ns)
    puts, subs = allowed(acl, "ingress", "put"), allowed(acl, "ingress", "declare_subscriber")

    def under(exprs, suffix=""):
        return [zenoh.KeyExpr(e + suffix) for e in exprs]

    def within(granted, exprs, suffix=""):
        return all(any(o.includes(zenoh.KeyExpr(g)) for o in under(exprs, suffix)) for g in granted)

    for name in puts:
        assert allowed(acl, "ingress", "reply")[name] == puts[name]  # it answers only with what it publishes
        assert allowed(acl, "egress", "reply")[name] == subs[name]  # and hears answers only on its inputs
        for message in ("declare_queryable", "liveliness_token"):
            assert within(allowed(acl, "ingress", message)[name], puts[name], "/@adv/**"), (name, message)
        for flow, message in (("ingress", "query"), ("ingress", "declare_liveliness_subscriber"),
                              ("egress", "liveliness_token")):
            assert within(allowed(acl, flow, message)[name], subs[name], "/@adv/**"), (name, flow, message)
        assert allowed(acl, "ingress", "liveliness_query")[name] == allowed(acl, "ingress", "delete")[name] == set()
    command = key("command", "east", ns)
    caches = allowed(acl, "ingress", "declare_queryable")
    assert {n for n, keys in caches.items() if any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(command + "/@adv/pub/z/1/_"))
                                                   for k in keys)} == {identity("avoidance", "east")}
    queries = allowed(acl, "ingress", "query")
    assert queries[RECORDER] == queries[VIEWER] == {f"{ns}/**/@adv/**"}
    assert queries[identity("perception", "east")] == {key("truth", v, ns) + "/@adv/**" for v in ("east", "north")}
    # the avoidance's command cache hears the queries of the sim, the launcher and the recorder
    assert allowed(acl, "egress", "query")[identity("avoidance", "east")] == {
        f"{ns}/**/@adv/**", f"{ns}/*/avoidance/command/@adv/**", command + "/@adv/**", f"{ns}/*/health/*/@adv/**"}


def test_shipped_router_config_is_the_generated_one():
    path, text = router_file("/etc/aca/certs", PAPER, "aca", ["tls/0.0.0.0:7447"])
    assert (ROOT / "deploy" / "secure" / "router.json5").read_text() == text, \
        "regenerate: aca certs /etc/aca/certs --scenario deploy/scenarios/paper.toml; copy its router.json5"
    secured, plain = zenoh.Config.from_json5(text), zenoh.Config.from_file(str(ROOT / "deploy/zenoh/router.json5"))
    assert json.loads(secured.get_json("qos")) == json.loads(plain.get_json("qos"))  # the radio may drop, secured too
    assert json.loads(secured.get_json("qos/network"))[0]["overwrite"]["congestion_control"] == "drop"


@pytest.mark.timeout(60)
def test_certs_verb_makes_one_certificate_per_identity_and_the_configs(tmp_path):
    out = tmp_path / "certs"
    started = time.monotonic()
    done = subprocess.run(aca("certs", str(out), "--scenario", str(SCENARIOS / "two_equipped.toml"),
                              "--router-name", "gcs.example"), cwd=ROOT, capture_output=True, text=True, timeout=50)
    assert done.returncode == 0, done.stderr
    print(f"aca certs, 15 identities: {time.monotonic() - started:.2f} s")
    names = identities(["east", "north"])
    assert len(names) == 15
    for name in ["ca", *names]:
        creds = credentials(out, name)
        assert stat.S_IMODE(creds.key.stat().st_mode) == 0o600
        subject = subprocess.run(["openssl", "x509", "-in", str(creds.cert), "-noout", "-subject"],
                                 capture_output=True, text=True, check=True).stdout
        assert subject.strip().endswith(f"CN = {name}" if name != "ca" else "CN = aca development CA")
    alt = subprocess.run(["openssl", "x509", "-in", str(out / "router.pem"), "-noout", "-ext", "subjectAltName"],
                         capture_output=True, text=True, check=True).stdout
    assert "DNS:gcs.example" in alt and "IP Address:127.0.0.1" in alt
    router = zenoh.Config.from_file(str(out / "router.json5"))
    assert json.loads(router.get_json("listen/endpoints")) == ["tls/0.0.0.0:7447"]
    client = zenoh.Config.from_file(str(out / "avoidance.east.json5"))
    assert json.loads(client.get_json("connect/endpoints")) == ["tls/gcs.example:7447"]
    assert json.loads(client.get_json("transport/link/tls/connect_certificate")) == str(out.resolve() / "avoidance.east.pem")
    assert '"aca/north/avoidance/command"' in (out / "router.json5").read_text()


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    path = tmp_path_factory.mktemp("certs")
    make_certs(path, identities(["uav2"]))
    return path


class SecureRouter:
    """An `aca router` process with the access control of ``namespace``, and the sessions opened on it."""

    def __init__(self, certs: Path, tmp: Path, ns: str):
        self.certs, self.ns = certs, ns
        port = free_port()
        self.endpoint = f"tls/127.0.0.1:{port}"
        config = write_config(tmp / "router.json5", router_config(certs, PAPER, ns), "test router")
        self.log = tmp / "router.log"
        with open(self.log, "wb") as f:
            self.proc = subprocess.Popen(aca("router", "--zenoh", str(config), "--listen", self.endpoint), cwd=ROOT,
                                         stdout=f, stderr=subprocess.STDOUT)
        self.sessions: list[zenoh.Session] = []
        self.buses: list[ZenohBus] = []
        wait_for_port(port, time.monotonic() + 30)

    def _config(self, config: dict) -> zenoh.Config:
        return zenoh.Config.from_json5(json.dumps({**config, "connect": {"endpoints": [self.endpoint]}}))

    def open(self, config: dict) -> zenoh.Session:
        session = zenoh.open(self._config(config))
        self.sessions.append(session)
        return session

    def _client(self, name: str, certs: Path | None = None) -> dict:
        config = client_config(certs or self.certs, name)
        config["transport"]["link"]["tls"]["root_ca_certificate"] = str(credentials(self.certs, name).ca)
        return config

    def session(self, name: str, certs: Path | None = None) -> zenoh.Session:
        """A client session presenting ``name``'s certificate (from ``certs``, by default the deployment's)."""
        return self.open(self._client(name, certs))

    def bus(self, name: str) -> ZenohBus:
        """The services' transport (last-sample caches, history) as ``name``."""
        bus = ZenohBus(self._config(self._client(name)))
        self.buses.append(bus)
        return bus

    def close(self) -> None:
        for b in self.buses:
            b.close()
        for s in self.sessions:
            s.close()
        self.proc.terminate()
        self.proc.wait(timeout=10)


@contextmanager
def secure_router(certs, tmp_path):
    router = SecureRouter(certs, tmp_path, namespace())
    try:
        yield router
    finally:
        router.close()


class Inbox:
    """What a subscriber received: (key, payload) in order."""

    def __init__(self, session: zenoh.Session, expr: str):
        self.got: list[tuple[str, bytes]] = []
        self.sub = session.declare_subscriber(expr, lambda s: self.got.append((str(s.key_expr), s.payload.to_bytes())))

    def wait_for(self, n: int, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while len(self.got) < n and time.monotonic() < deadline:
            time.sleep(0.02)


SETTLE_S = 0.5


@pytest.mark.timeout(60)
def test_a_session_without_a_valid_certificate_cannot_connect(certs, tmp_path):
    rogue = tmp_path / "rogue"
    make_certs(rogue, ["avoidance.uav2"])  # the right name, another CA
    with secure_router(certs, tmp_path) as router:
        ca_only = {"mode": "client", "scouting": {"multicast": {"enabled": False}},
                   "transport": {"link": {"tls": {"root_ca_certificate": str(credentials(certs, "ca").ca)}}}}
        with pytest.raises(zenoh.ZError):
            router.open(ca_only)
        with pytest.raises(zenoh.ZError):
            router.session("avoidance.uav2", certs=rogue)
        with pytest.raises(zenoh.ZError):  # plain TCP to the TLS port
            router.open({"mode": "client", "scouting": {"multicast": {"enabled": False}},
                         "connect": {"endpoints": [router.endpoint.replace("tls/", "tcp/")]}})
        router.session("avoidance.uav2")  # the real certificate connects


@pytest.mark.timeout(60)
def test_a_valid_certificate_of_the_wrong_identity_cannot_publish_a_command(certs, tmp_path):
    with secure_router(certs, tmp_path) as router:
        command, detections = key("command", "uav2", router.ns), key("detections", "uav2", router.ns)
        sim = Inbox(router.session("sim"), command)
        recorder = Inbox(router.session(RECORDER), f"{router.ns}/**")
        time.sleep(SETTLE_S)
        forger = router.session("perception.uav2")  # it hears of the recorder's <ns>/**, so it does send
        forged, own = forger.declare_publisher(command), forger.declare_publisher(detections)
        avoidance = router.session("avoidance.uav2").declare_publisher(command)
        time.sleep(SETTLE_S)
        for _ in range(5):
            forged.put(b"forged")
            own.put(b"detections")
        for _ in range(5):
            avoidance.put(b"genuine")
        sim.wait_for(5)
        recorder.wait_for(10)
        time.sleep(SETTLE_S)
        assert sim.got == [(command, b"genuine")] * 5
        assert sorted(recorder.got) == sorted([(command, b"genuine")] * 5 + [(detections, b"detections")] * 5)


@pytest.mark.timeout(60)
def test_a_valid_certificate_of_the_wrong_identity_cannot_read_what_it_is_not_allowed(certs, tmp_path):
    with secure_router(certs, tmp_path) as router:
        command, truth = key("command", "uav2", router.ns), key("truth", "uav2", router.ns)
        sim = Inbox(router.session("sim"), command)
        perception = router.session("perception.uav2")
        spy_command, spy_all = Inbox(perception, command), Inbox(perception, f"{router.ns}/**")
        spy_truth = Inbox(perception, truth)  # what it may read: the control
        time.sleep(SETTLE_S)
        router.session("avoidance.uav2").declare_publisher(command).put(b"command")
        router.session("sim").declare_publisher(truth).put(b"truth")
        sim.wait_for(1)
        spy_truth.wait_for(1)
        time.sleep(SETTLE_S)
        assert sim.got == [(command, b"command")] and spy_truth.got == [(truth, b"truth")]
        assert spy_command.got == []
        assert spy_all.got == [(truth, b"truth")]  # its session's own delivery of the truth it may read


@pytest.mark.timeout(60)
def test_a_late_subscriber_gets_the_last_sample_from_its_producer_s_cache_and_from_no_one_else(certs, tmp_path):
    """What a restarted service relies on, through the secured router: the history of its inputs."""
    with secure_router(certs, tmp_path) as router:
        command, detections = key("command", "uav2", router.ns), key("detections", "uav2", router.ns)
        forger = router.bus("perception.uav2")
        forger.publish(command, b"forged")  # its cache holds a forged command
        forger.publish(detections, b"detections")
        router.bus("avoidance.uav2").publish(command, b"genuine")
        time.sleep(SETTLE_S)
        got: dict[str, list] = {"sim": [], "estimation": [], "spy": []}
        router.bus("sim").subscribe(command, lambda k, p: got["sim"].append(p))
        router.bus("estimation.uav2").subscribe(detections, lambda k, p: got["estimation"].append(p))
        router.bus("conflict.uav2").subscribe(detections, lambda k, p: got["spy"].append(p))  # not its input
        deadline = time.monotonic() + 10
        while not (got["sim"] and got["estimation"]) and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(SETTLE_S)
        assert got == {"sim": [b"genuine"], "estimation": [b"detections"], "spy": []}


@pytest.mark.timeout(240)
def test_up_secure_completes_with_the_trajectory_of_the_plain_run(tmp_path):
    text = (SCENARIOS / "paper.toml").read_text().replace("duration_s = 260.0", "duration_s = 20.0")
    path = tmp_path / "paper20.toml"
    path.write_text(text)
    out, rec = tmp_path / "up", tmp_path / "run.mcap"
    started = time.monotonic()
    up = subprocess.run(aca("up", str(path), "--secure", "--namespace", namespace(), "--out", str(out),
                            "--record", str(rec)), cwd=ROOT, capture_output=True, text=True, timeout=200)
    assert up.returncode == 0, up.stderr[-3000:]
    print(f"aca up --secure, 20 s of scenario: {time.monotonic() - started:.1f} s")
    assert (out / "certs" / "avoidance.uav2.pem").exists() and (out / "zenoh" / "router.json5").exists()
    scenario = load_scenario(path)
    flight = fly(scenario)
    write_report(tmp_path / "sim", scenario, flight.truths, flight.consumed_commands())
    assert (out / "trajectory.csv").read_bytes() == (tmp_path / "sim" / "trajectory.csv").read_bytes()
    inspect = subprocess.run(aca("inspect", str(rec)), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert inspect.returncode == 0, inspect.stderr
    for topic in ("truth", "command", "viz_scene"):
        assert TOPICS[topic].suffix in inspect.stdout


KILL_TICK = 400
"""Of the 1200 ticks of 60 s of the paper encounter: 20 s in, tracks held and the manoeuvre under way."""


@pytest.mark.timeout(150)
def test_up_secure_restarts_a_service_killed_mid_flight_and_the_flight_completes_safely(tmp_path):
    path = scenario(tmp_path, "paper", duration=60.0)
    out, rec, ns = tmp_path / "up", tmp_path / "run.mcap", namespace()
    started = time.monotonic()
    proc = subprocess.Popen(aca("up", str(path), "--secure", "--namespace", ns, "--out", str(out), "--record", str(rec)),
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    stderr: list[str] = []
    reader = threading.Thread(target=lambda: stderr.extend(proc.stderr), daemon=True)
    reader.start()
    viewer, tick = None, [-1]

    def running(predicate):
        def check():
            assert proc.poll() is None, "".join(stderr)[-3000:]
            return predicate()
        return check

    try:
        wait_until(running(lambda: any(" router tls/" in line for line in stderr)), 120, "aca up to start")
        router = next(line for line in stderr if " router tls/" in line).split(" router ")[1].split(",")[0]
        viewer = ZenohBus(zenoh_config(mode=None, connect=[router], file=out / "zenoh" / f"{VIEWER}.json5"))
        viewer.subscribe(key("truth", "uav2", ns), lambda _k, p: tick.__setitem__(
            0, max(tick[0], round(json.loads(p)["header"]["stamp_ns"] * 1e-9 / DT_S))))
        wait_until(running(lambda: tick[0] >= KILL_TICK), 120, f"tick {KILL_TICK}")
        kill_ns, kill_tick = time.time_ns(), tick[0]
        os.kill(victim_pid(proc.pid, "estimation"), signal.SIGKILL)
        proc.wait(timeout=120)
        reader.join(timeout=10)
    finally:
        if viewer is not None:
            viewer.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    took_s = time.monotonic() - started
    text = "".join(stderr)
    assert_flew_safely(proc, text, out, 1200)
    assert "estimation-uav2 exited with status -9" in text

    with open(rec, "rb") as f:
        messages = [(c.topic, m.data) for _, c, m in make_reader(f).iter_messages()]
    events = [msgspec.json.decode(d, type=SupervisorEvent) for t, d in messages if "/supervisor/" in t]
    assert [(e.service, e.event, e.exit_status, e.restarts) for e in events] == [
        ("estimation", "exited", -9, 1), ("estimation", "restarted", 0, 1)]
    # The test and the launcher each see the ticks through their own subscription, both lagging the sim
    # under load; in lockstep the sim cannot run on far past a dead estimation.
    assert -1.0 <= events[0].header.stamp_ns * 1e-9 - kill_tick * DT_S <= 5.0, (events[0], kill_tick)
    firsts = [h.wall_ns for h in (msgspec.json.decode(d, type=Health) for t, d in messages
                                  if t == key("health", "uav2", ns, service="estimation"))
              if h.header.seq == 1 and h.wall_ns > kill_ns]  # the new process's first output
    assert len(firsts) == 1
    print(f"aca up --secure, 60 s of scenario, estimation killed at tick {kill_tick}: {took_s:.1f} s; "
          f"kill to the new estimation's first output {(firsts[0] - kill_ns) * 1e-9:.2f} s")
