"""`aca up`: the whole stack as separate OS processes over Zenoh.

Starts a Zenoh router (Zenoh's own router mode, in a process of its own)
unless an endpoint is given, then one process per service instance of the
graph, collects the truths and commands from the bus exactly as the
in-process run does, writes the same report, and stops everything it
started.

It supervises what it started (:class:`Supervisor`): a service or the
router that exits before the end of the run, whatever its status, is
started again after an exponential back-off, at most a few times
(:class:`RestartPolicy`); each exit and restart is logged and published as
a :class:`schemas.SupervisorEvent`, so the recording shows it. In lockstep
the sim simply waits for the restarted service, which rebuilds its state
from the inputs it gets (each subscription starts with the latest sample of
its key, :mod:`services.runtime.zenoh_bus`). A process with no restart left,
the sim or the recorder exiting, or a run that stops making progress fails
the launch loudly (exit 1, with the tail of the culprit's log).
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import msgspec

from uav_aca.schemas import Header, Health, SupervisorEvent, key, load_scenario, split_key, wildcard
from uav_aca.services.graph import PIPELINE, WORLD, instances, mavlink_instances
from uav_aca.services.runtime.zenoh_bus import ZenohBus, zenoh_config
from uav_aca.services.secure import LAUNCHER, RECORDER, SecureRun, identity
from uav_aca.services.simulate import Collector, Flight
from uav_aca.services.warmup import warm

STARTUP_TIMEOUT_S = 180.0
STOP_TIMEOUT_S = 10.0
SETTLE_S = 0.5


def _ephemeral_low() -> int:
    """The lowest port the kernel hands out to outgoing connections (Linux; IANA's 49152 elsewhere)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 49152


def free_port() -> int:
    """A loopback port free now, below the ephemeral range.

    The port is bound later by a child process: one from the ephemeral range
    (what ``bind(0)`` returns) may be taken in between as the source port of
    any process's outgoing connection (seen in CI: "Address already in use"
    for a service's listener). Below the range only explicit binds compete.
    """
    low = _ephemeral_low()
    pick = random.SystemRandom()
    for _ in range(64):
        port = pick.randrange(min(10000, low // 2), low)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket() as s:  # a crowded range: the kernel's choice
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_endpoint() -> str:
    """A Zenoh endpoint on a free loopback port."""
    return f"tcp/127.0.0.1:{free_port()}"


def peer_config(router: str):
    """Peer mode on a loopback port of its own, connected to ``router``.

    Peers learn each other's endpoints from the router (gossip) and then
    talk directly: one network leg per hop instead of two through the
    router. Multicast scouting stays off.
    """
    return zenoh_config(mode="peer", connect=[router], listen=[loopback_endpoint()])


def wait_for_port(port: int, deadline: float) -> None:
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"router on port {port} did not come up")


def start_router(log_dir: Path, children: list, secure: SecureRun | None = None) -> str:
    """A router process of our own on a free loopback port, appended to ``children``; its endpoint once it listens.

    ``secure``: the secured router (TLS, mutual authentication, access control).
    """
    port = free_port()
    endpoint = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    config = ["--zenoh", str(secure.router)] if secure else []
    children.append(spawn("router", aca("router", "--listen", endpoint, *config), log_dir))
    wait_for_port(port, time.monotonic() + 30.0)
    return endpoint


def aca(*args: str) -> list[str]:
    """The command line of an `aca` verb in a child process (the same interpreter)."""
    return [sys.executable, "-m", "uav_aca.services.cli", *args]


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log: Path
    argv: list[str]

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


class LaunchError(RuntimeError):
    pass


def spawn(name: str, argv: list[str], log_dir: Path, *, restart: bool = False) -> Child:
    """Start ``argv`` with its output in ``log_dir/<name>.log`` (a restart appends to its predecessor's)."""
    log = log_dir / f"{name}.log"
    with open(log, "ab" if restart else "wb") as f:
        if restart:
            f.write(b"--- restarted by aca up ---\n")
            f.flush()
        # Unbuffered: what a process said before it was killed is in its log.
        proc = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, start_new_session=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
    return Child(name, proc, log, argv)


@dataclass(frozen=True)
class RestartPolicy:
    """How `aca up` restarts a process that exits before the end of the run.

    Each process is restarted at most ``max_restarts`` times (0: its first
    exit fails the run); the n-th restart of a process waits
    ``backoff_s * 2**(n-1)`` seconds, so one that keeps crashing does not
    spin and one that crashed once is back at once.
    """

    max_restarts: int = 3
    backoff_s: float = 0.5

    def delay_s(self, restarts: int) -> float:
        """The wait before the restart that follows ``restarts`` earlier ones."""
        return self.backoff_s * 2.0 ** restarts


NOT_RESTARTED = ("sim", "recorder")
"""Their exit fails the run: the sim holds the world (a new one would fly the scenario from its start)
and the recorder its file (a new one would overwrite it; `aca inspect --recover` rebuilds a killed one's)."""


@dataclass
class _Watched:
    child: Child
    service: str
    vehicle: str
    restarts: int = 0
    due: float | None = None
    """Monotonic time of the pending restart."""


class Supervisor:
    """Watches the processes of one run and restarts the ones that exit, as ``policy`` allows.

    ``children`` is the run's list of processes (what :func:`stop_all`
    stops): a restarted process takes its predecessor's place in it. Every
    exit and restart is printed to ``log`` and given to ``publish(key,
    payload)`` as a :class:`SupervisorEvent` for
    ``<ns>/<vehicle>/supervisor/<service>``, stamped with ``stamp()``, the
    scenario time the run had reached.
    """

    def __init__(self, children: list[Child], publish: Callable[[str, bytes], None], namespace: str,
                 policy: RestartPolicy, log_dir: Path, stamp: Callable[[], int], log=sys.stderr):
        self.children = children
        self.publish = publish
        self.namespace = namespace
        self.policy = policy
        self.log_dir = log_dir
        self.stamp = stamp
        self.log = log
        self.events = 0
        self._watched: list[_Watched] = []
        self._encode = msgspec.json.Encoder().encode

    @property
    def restarts(self) -> int:
        """Restarts so far, of every process."""
        return sum(w.restarts for w in self._watched)

    def watch(self, child: Child, service: str, vehicle: str = WORLD) -> None:
        self._watched.append(_Watched(child, service, vehicle))

    def poll(self) -> bool:
        """Notice exits and start the restarts that are due; whether anything happened.

        Raises :class:`LaunchError` when a process exits with no restart left.
        """
        acted = False
        now = time.monotonic()
        for w in self._watched:
            if w.due is not None:
                if now >= w.due:
                    w.due = None
                    new = spawn(w.child.name, w.child.argv, self.log_dir, restart=True)
                    self.children[self.children.index(w.child)] = new
                    w.child = new
                    self._event(w, "restarted")
                    print(f"aca up: {w.child.name} restarted ({w.restarts} of {self.policy.max_restarts})",
                          file=self.log, flush=True)
                    acted = True
                continue
            code = w.child.proc.poll()
            if code is None or (w.service == "sim" and code == 0):  # the sim exits 0 after its last tick
                continue
            acted = True
            if w.service in NOT_RESTARTED or w.restarts >= self.policy.max_restarts:
                self._event(w, "failed", code)
                after = f" (after {w.restarts} restart{'s' * (w.restarts > 1)})" if w.restarts else ""
                raise LaunchError(f"{w.child.name} exited with status {code} before the end of the run{after}:\n"
                                  f"{w.child.tail()}")
            backoff = self.policy.delay_s(w.restarts)
            w.restarts += 1
            w.due = now + backoff
            self._event(w, "exited", code, backoff)
            print(f"aca up: {w.child.name} exited with status {code} at t = {self.stamp() * 1e-9:.2f} s; "
                  f"restart {w.restarts} of {self.policy.max_restarts} in {backoff:.1f} s", file=self.log, flush=True)
        return acted

    def _event(self, w: _Watched, event: str, exit_status: int = 0, backoff_s: float = 0.0) -> None:
        self.events += 1
        msg = SupervisorEvent(header=Header(stamp_ns=self.stamp(), seq=self.events, source="supervisor"),
                              service=w.service, vehicle=w.vehicle, event=event, exit_status=exit_status,
                              restarts=w.restarts, backoff_s=backoff_s, wall_ns=time.time_ns())
        self.publish(key("supervisor", w.vehicle, self.namespace, service=w.service), self._encode(msg))


class HealthWatch:
    """The latest health of every service on the bus, to say which one a stalled run waits for."""

    def __init__(self, bus, namespace: str):
        self.namespace = namespace
        self.seen: dict[tuple[str, str], tuple[Health, float]] = {}
        self._decode = msgspec.json.Decoder(Health).decode
        bus.subscribe(wildcard("health", namespace), self.handle)

    def handle(self, k: str, payload: bytes) -> None:
        try:
            parts = split_key(k, self.namespace)
            self.seen[(parts.parts["service"], parts.vehicle)] = (self._decode(payload), time.monotonic())
        except (msgspec.ValidationError, msgspec.DecodeError, ValueError, KeyError):
            pass  # a diagnosis aid only: a bad health message is simply not used

    def late(self, stamp_ns: int, equipped: list[str], children: list[Child]) -> str:
        """Who has not processed ``stamp_ns`` (the last truth), first on the loop first, and where its log is."""
        logs = {c.name: c.log for c in children}
        now = time.monotonic()
        for vehicle in equipped:
            for service in PIPELINE:
                seen = self.seen.get((service, vehicle))
                log = logs.get(f"{service}-{vehicle}")
                if seen is None:
                    return (f"waiting for {service} of {vehicle}, which never published its health "
                            f"(still starting or compiling?); its log: {log}")
                health, at = seen
                if health.header.stamp_ns < stamp_ns:
                    return (f"waiting for {service} of {vehicle} to process t = {stamp_ns * 1e-9:.2f} s: it is at "
                            f"t = {health.header.stamp_ns * 1e-9:.2f} s ({health.inputs} inputs, {health.outputs} "
                            f"outputs, {health.rejects} rejected), its last health {now - at:.0f} s ago; "
                            f"its log: {log}")
        return f"every service processed t = {stamp_ns * 1e-9:.2f} s: waiting for the sim; its log: {logs.get('sim-world')}"


def stop_all(children: list[Child], last: str | None = "recorder") -> None:
    """SIGTERM every child (``last`` once the others are gone), then SIGKILL what is still there."""
    first = [c for c in children if c.name != last]
    _terminate(first)
    time.sleep(0.3 if len(first) < len(children) else 0.0)  # the last messages reach the recorder
    _terminate([c for c in children if c.name == last])


def _terminate(children: list[Child]) -> None:
    for c in children:
        if c.proc.poll() is None:
            c.proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for c in children:
        try:
            c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(c.proc.pid, signal.SIGKILL)
            c.proc.wait()


def up(scenario_path: str, *, connect: str | None = None, namespace: str = "aca", realtime: bool = False,
       out: Path | None = None, record: str | Path | None = None, stall_timeout_s: float = 30.0,
       secure: bool = False, certs: Path | None = None, restart: RestartPolicy = RestartPolicy(),
       log=sys.stderr) -> Flight:
    """Run the scenario across processes to its last tick; the collected Flight (LaunchError on failure).

    The kernels are compiled (or loaded) first, in this process (:func:`services.warmup.warm`): the
    watchdog's clocks start after that.

    ``secure``: every process a TLS client of the secured router, with the
    certificate of its identity (from ``certs``, else made in the out dir).
    ``restart``: how processes that exit are restarted.
    """
    scenario = load_scenario(Path(scenario_path))
    warm(scenario, log, prefix="aca up")
    log_dir = Path(out) / "logs" if out else Path(tempfile.mkdtemp(prefix="aca-up-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    children: list[Child] = []
    bus = None
    profile = None
    completed = False
    if secure:
        if connect is not None and certs is None:
            raise LaunchError("--secure --connect needs --certs: certificates the router's CA signed")
        try:
            profile = SecureRun.prepare(scenario, namespace, log_dir.parent if out else log_dir, certs)
        except (OSError, RuntimeError, ValueError) as exc:
            raise LaunchError(f"secure profile: {exc}") from exc

    def link(name: str) -> list[str]:
        """How the process of identity ``name`` reaches the bus: its client config, or a peer listener."""
        return ["--zenoh", str(profile.client(name))] if profile else ["--listen", loopback_endpoint()]

    try:
        own_router = connect is None
        if own_router:
            connect = start_router(log_dir, children, profile)
        bus = ZenohBus(zenoh_config(mode=None, connect=[connect], file=profile.client(LAUNCHER)) if profile
                       else peer_config(connect))
        flight = Flight(scenario)
        Collector(flight, bus, namespace, live=realtime)
        health = HealthWatch(bus, namespace)

        def stamp() -> int:
            with bus.lock:
                return flight.truths[-1].header.stamp_ns if flight.truths else 0

        def publish(k: str, payload: bytes) -> None:
            with bus.lock:
                bus.publish(k, payload)

        supervisor = Supervisor(children, publish, namespace, restart, log_dir, stamp, log)
        if own_router:
            supervisor.watch(children[0], "router")
        recorder = None
        if record:
            recorder = spawn("recorder", aca("service", "recorder", "--out", str(record), "--scenario",
                                             str(scenario_path), "--connect", connect, *link(RECORDER),
                                             "--namespace", namespace), log_dir)
        for service, vehicle in instances(scenario):
            argv = aca("service", service, "--scenario", str(scenario_path), "--connect", connect,
                       *link(identity(service, vehicle)), "--namespace", namespace)
            if vehicle != WORLD:
                argv += ["--vehicle", vehicle]
            if realtime:
                argv.append("--realtime")
            if service == "sim" and record:
                argv.append("--wait-recorder")
            children.append(spawn(f"{service}-{vehicle}", argv, log_dir))
            supervisor.watch(children[-1], service, vehicle)
        if recorder is not None:
            children.append(recorder)  # stopped last, once the services have said everything
            supervisor.watch(recorder, "recorder")
        print(f"aca up: {len(children)} processes, namespace {namespace!r}, router {connect}, logs in {log_dir}",
              file=log)
        started = time.monotonic()
        progress, last_count = time.monotonic(), 0
        while True:
            with bus.lock:
                done = flight.complete()
                count = len(flight.truths)
                # Until the first command, every service's first step may be compiling its kernels
                # (numba, on a cold cache tens of seconds with all processes sharing the cores).
                limit = stall_timeout_s if flight.commands else max(stall_timeout_s, STARTUP_TIMEOUT_S)
            if done:
                time.sleep(SETTLE_S)  # the last tick's scenes reach the recorder before anyone stops
                completed = True
                return flight
            time.sleep(0.1)
            acted = supervisor.poll()
            with bus.lock:
                flight.restarts = supervisor.restarts
            now = time.monotonic()
            if count != last_count or acted:  # a restart starts the stall clock again
                progress, last_count = now, count
            elif last_count == 0 and now - started > STARTUP_TIMEOUT_S:
                with bus.lock:
                    missing = sorted(f"{s}-{v}" for s, v in instances(scenario) if (s, v) not in health.seen)
                raise LaunchError(f"no truth after {STARTUP_TIMEOUT_S:.0f} s: services did not come up; no health "
                                  f"from {', '.join(missing) or 'none missing'}; logs in {log_dir}")
            elif last_count and now - progress > limit:
                with bus.lock:
                    why = health.late(stamp(), [v.id for v in scenario.vehicles if v.equipped], children)
                    seen = flight.untrustworthy()
                raise LaunchError(f"no progress for {limit:.0f} s at {last_count} truth messages: {why}"
                                  + (f"; {seen}" if seen else ""))
    finally:
        stop_all(children)
        if bus is not None:
            bus.close()
        if completed and not out:  # a temporary log folder is kept only to explain a failure
            shutil.rmtree(log_dir, ignore_errors=True)


def up_mavlink(scenario_path: str, endpoint: str, *, vehicle: str | None = None, stale_after_s: float = 2.0,
               vehicle_type: str = "copter", firmware: str = "ardupilot", connect: str | None = None,
               namespace: str = "aca",
               out: Path | None = None, record: str | Path | None = None, restart: RestartPolicy = RestartPolicy(),
               log=sys.stderr) -> None:
    """`aca up --mavlink`: an autopilot's vehicle on ``endpoint`` in place of the sim (the MAVLink edge), the
    rest of its pipeline live, until the edge has flown the scenario's duration in the autopilot's time.

    ``vehicle``: the equipped vehicle the autopilot flies (default: the scenario's only one); ``vehicle_type``
    what the edge commands (``copter``: velocity setpoints, ``plane``: attitude targets), ``firmware`` in whose
    modes (``ardupilot``, ``px4``). ``record``: the
    edge records the namespace and its link to this MCAP file (:mod:`services.mavlink.recording`). LaunchError
    when a process fails for good, or the edge exits with an error.
    """
    from uav_aca.services.mavlink.edge import EdgeConfig  # pymavlink only for the runs that use it

    scenario = load_scenario(Path(scenario_path))
    ids = [v.id for v in scenario.vehicles if v.equipped]
    if vehicle is None and len(ids) != 1:
        raise LaunchError(f"--mavlink: {len(ids)} equipped vehicles in {scenario.name!r}; --vehicle picks one")
    vehicle = vehicle or ids[0]
    try:  # what the edge will refuse, said before anything compiles or starts
        roles = mavlink_instances(scenario, vehicle)
        EdgeConfig.from_scenario(scenario, vehicle, stale_after_s=stale_after_s, vehicle_type=vehicle_type,
                                 firmware=firmware)
    except ValueError as exc:
        raise LaunchError(str(exc)) from None
    warm(scenario, log, prefix="aca up")
    log_dir = Path(out) / "logs" if out else Path(tempfile.mkdtemp(prefix="aca-up-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    children: list[Child] = []
    bus = None
    try:
        own_router = connect is None
        if own_router:
            connect = start_router(log_dir, children)
        bus = ZenohBus(peer_config(connect))

        def publish(k: str, payload: bytes) -> None:
            with bus.lock:
                bus.publish(k, payload)

        # Its events are stamped 0: the scenario's time is the autopilot's, which the launcher does not hear.
        supervisor = Supervisor(children, publish, namespace, restart, log_dir, lambda: 0, log)
        if own_router:
            supervisor.watch(children[0], "router")
        edge = None
        for service, v in roles:
            argv = aca("service", service, "--scenario", str(scenario_path), "--connect", connect,
                       "--listen", loopback_endpoint(), "--namespace", namespace, "--vehicle", v, "--realtime")
            if service == "mavlink":
                argv += ["--endpoint", endpoint, "--stale-after", str(stale_after_s), "--vehicle-type", vehicle_type,
                         "--firmware", firmware]
                if record:
                    argv += ["--record", str(record)]
            children.append(spawn(f"{service}-{v}", argv, log_dir))
            if service == "mavlink":
                edge = children[-1]  # its exit ends the run: not restarted (a new one would start the clock anew)
            else:
                supervisor.watch(children[-1], service, v)
        print(f"aca up: {len(children)} processes, MAVLink {endpoint} for {vehicle!r}, router {connect}, "
              f"logs in {log_dir}", file=log, flush=True)
        while edge.proc.poll() is None:
            time.sleep(0.1)
            supervisor.poll()
        if edge.proc.returncode != 0:
            raise LaunchError(f"{edge.name} exited with status {edge.proc.returncode}:\n{edge.tail()}")
    finally:
        stop_all(children)
        if bus is not None:
            bus.close()
