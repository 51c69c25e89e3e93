"""The `aca` command line: one verb per job (see README, "Command line")."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from collections import Counter
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def scenarios_dir() -> Path:
    """The shipped scenarios: ./deploy/scenarios if run from a checkout, else the package's checkout."""
    here = Path.cwd() / "deploy" / "scenarios"
    return here if here.is_dir() else REPO_ROOT / "deploy" / "scenarios"


def _load(path: str):
    """The scenario at ``path``; on a missing or invalid file one line naming it and the field, exit 2."""
    from uav_aca.schemas import ScenarioError, load_scenario

    try:
        return load_scenario(Path(path))
    except (OSError, ScenarioError) as exc:
        print(f"aca: {exc}", file=sys.stderr)
        sys.exit(2)


def _firmware(args, verb: str) -> None:
    """``--firmware`` with ``--vehicle-type``: a pair the MAVLink edge does not command is one line, exit 2."""
    from uav_aca.services.mavlink import codec

    try:
        codec.modes_of(args.firmware, args.vehicle_type)
    except ValueError as exc:
        print(f"{verb}: {exc}", file=sys.stderr)
        sys.exit(2)


def cmd_schemas(args) -> int:
    from uav_aca.schemas import write_schemas

    try:
        written = write_schemas(Path(args.dir))
    except OSError as exc:
        print(f"aca schemas: {exc.filename or args.dir}: cannot write: {exc.strerror or exc}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0


def cmd_encounters(args) -> int:
    from uav_aca.services.encounters import run

    if args.file == "-":
        return run(sys.stdin.buffer, sys.stdout.buffer)
    try:
        f = open(args.file, "rb")
    except OSError as exc:
        print(f"aca encounters: {args.file}: cannot read: {exc.strerror or exc}", file=sys.stderr)
        return 2
    with f:
        return run(f, sys.stdout.buffer)


def _fly_and_report(scenario, out: Path) -> dict:
    """Fly in-process and write the report; a run that stalls is one line and exit 1."""
    from uav_aca.services.report import write_report
    from uav_aca.services.simulate import fly

    try:
        flight = fly(scenario)
    except RuntimeError as exc:
        print(f"aca simulate: FAILED: {exc}", file=sys.stderr)
        sys.exit(1)
    return write_report(out, scenario, flight.truths, flight.consumed_commands(), flight.assessments)


def _print_summary(summary: dict, title: str, out: Path, as_json: bool) -> None:
    from uav_aca.services.report import format_summary

    if as_json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_summary(summary, title))
        print(f"  summary.json, trajectory.csv and figures in {out}/")


def cmd_simulate(args) -> int:
    scenario = _load(args.scenario)
    summary = _fly_and_report(scenario, Path(args.out))
    _print_summary(summary, f"{scenario.name}: {scenario.duration_s:g} s in-process", Path(args.out), args.json)
    return 1 if summary["loss_of_separation"] else 0


def cmd_demo(args) -> int:
    """The paper's encounter with the noisy radar, every service its own process over Zenoh."""
    from uav_aca.services.launch import LaunchError, up
    from uav_aca.services.report import write_report

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    paper = (scenarios_dir() / "paper.toml").read_text()
    if "[sensors]" in paper:
        sys.exit("aca demo: paper.toml already has a [sensors] section")
    scenario_path = out / "paper_radar.toml"
    scenario_path.write_text(paper + '\n[sensors]\nkind = "radar"   # added by aca demo: the noisy radar\n')
    recording = Path(args.record)
    recording.parent.mkdir(parents=True, exist_ok=True)
    try:
        flight = up(str(scenario_path), out=out, record=recording)
    except LaunchError as exc:
        print(f"aca demo: FAILED: {exc}", file=sys.stderr)
        return 1
    s = write_report(out, flight.scenario, flight.truths, flight.consumed_commands(), flight.assessments)
    from uav_aca.services.graph import instances
    from uav_aca.services.report import format_summary, run_ok

    processes = len(instances(flight.scenario)) + 2  # and a router and the recorder
    print(format_summary(s, f"paper encounter, noisy radar, {len(flight.truths) // len(flight.scenario.vehicles)} "
                            f"ticks across {processes} processes"))
    print(f"  summary.json, trajectory.csv, figures and logs in {out}/")
    print(f"  recording: {recording} (aca inspect / aca replay it, or open it in Foxglove with "
          f"deploy/foxglove/layout.json)")
    return _verdict("aca demo", flight, 0 if run_ok(s) else 1)


def _zenoh_config(args):
    """The --zenoh file as written, else a client of the router at --connect (default: local);
    with --listen, a peer listening there (peers then also talk directly)."""
    from uav_aca.services.runtime.zenoh_bus import DEFAULT_ROUTER

    connect = [args.connect] if args.connect else (None if args.zenoh else [DEFAULT_ROUTER])
    mode = "peer" if args.listen else (None if args.zenoh else "client")
    return _checked_zenoh_config(args, mode=mode, connect=connect, listen=[args.listen] if args.listen else None)


def _checked_zenoh_config(args, **kwargs):
    """``zenoh_config(**kwargs)`` with the --zenoh file; a file or endpoint Zenoh rejects is one line, exit 2."""
    import zenoh

    from uav_aca.services.runtime.zenoh_bus import zenoh_config

    try:
        return zenoh_config(**kwargs, file=args.zenoh)
    except zenoh.ZError as exc:
        reason = (str(exc).strip().splitlines() or ["rejected"])[0]
        print(f"aca {args.verb}: Zenoh config (--zenoh {args.zenoh or '-'}, --connect, --listen): {reason}",
              file=sys.stderr)
        sys.exit(2)


def cmd_service(args) -> int:
    """One service of one vehicle in this process, until SIGINT/SIGTERM (the sim: until its last tick)."""
    import threading

    from uav_aca.services.graph import WORLD, instances, make_core
    from uav_aca.services.runtime.serve import install_stop_handlers, serve
    from uav_aca.services.runtime.zenoh_bus import ZenohBus

    stop = threading.Event()
    install_stop_handlers(stop)
    if args.name == "recorder":
        from uav_aca.services.recorder import record

        if not args.out:
            sys.exit("aca service recorder: --out FILE.mcap is required")
        config = {"connect": args.connect or "", "listen": args.listen or "", "zenoh": args.zenoh or ""}
        return record(lambda: ZenohBus(_zenoh_config(args)), args.namespace, args.out,
                      scenario_path=args.scenario, stop=stop, config=config)
    if not args.scenario:
        sys.exit(f"aca service {args.name}: --scenario FILE is required")
    scenario = _load(args.scenario)
    vehicle = args.vehicle or WORLD
    if args.name == "mavlink":
        from uav_aca.services.graph import mavlink_instances
        from uav_aca.services.mavlink.edge import EdgeConfig, serve_edge

        _firmware(args, "aca service mavlink")
        try:
            config = EdgeConfig.from_scenario(scenario, vehicle, stale_after_s=args.stale_after,
                                              vehicle_type=args.vehicle_type, firmware=args.firmware)
            pipeline = set(mavlink_instances(scenario, vehicle)[1:])
        except ValueError as exc:
            sys.exit(f"aca service mavlink: {exc}")
        if not args.endpoint:
            sys.exit("aca service mavlink: --endpoint (a pymavlink connection string) is required")
        bus = ZenohBus(_zenoh_config(args))
        if not args.record:
            return serve_edge(config, args.endpoint, bus, args.namespace, wait_for=pipeline, stop=stop)
        from uav_aca.services.mavlink.recording import recording

        with recording(bus, args.namespace, args.record, scenario_path=args.scenario, config=config,
                       endpoint=args.endpoint) as journal:
            return serve_edge(config, args.endpoint, bus, args.namespace, wait_for=pipeline, stop=stop,
                              journal=journal)
    try:
        core = make_core(args.name, scenario, vehicle)
    except ValueError as exc:
        sys.exit(f"aca service: {exc}")
    wait_for = set(instances(scenario)) - {("sim", WORLD)} if args.name == "sim" else set()
    if args.name == "sim" and args.wait_recorder:
        wait_for.add(("recorder", WORLD))
    from uav_aca.services.provenance import package_versions, scenario_digest

    banner = (f"uav-aca {package_versions()['uav-aca']}, scenario {scenario.name!r} "
              f"(sha256 {scenario_digest(scenario)}), pid {os.getpid()}")
    return serve(core, ZenohBus(_zenoh_config(args)), args.namespace, wait_for=wait_for,
                 realtime=args.realtime, dt_ns=round(scenario.dt_s * 1e9), stop=stop, banner=banner)


def cmd_router(args) -> int:
    """A Zenoh router (Zenoh's own router mode) until SIGINT/SIGTERM."""
    import threading

    import zenoh

    from uav_aca.services.runtime.serve import install_stop_handlers
    from uav_aca.services.runtime.zenoh_bus import DEFAULT_ROUTER

    stop = threading.Event()
    install_stop_handlers(stop)
    # A config file's own listen endpoints stand unless --listen replaces them.
    listen = [args.listen] if args.listen else (None if args.zenoh else [DEFAULT_ROUTER])
    config = _checked_zenoh_config(args, mode="router", listen=listen)
    session = zenoh.open(config)
    try:
        print(f"aca router: listening on {', '.join(json.loads(config.get_json('listen/endpoints')))}", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0


def cmd_up(args) -> int:
    from uav_aca.services.launch import LaunchError, RestartPolicy, up
    from uav_aca.services.report import summarise, write_report

    _load(args.scenario)  # a bad file is one line and exit 2, before anything starts
    if args.mavlink:
        from uav_aca.services.launch import up_mavlink

        _firmware(args, "aca up")
        try:
            up_mavlink(args.scenario, args.mavlink, vehicle=args.vehicle, stale_after_s=args.stale_after,
                       vehicle_type=args.vehicle_type, firmware=args.firmware,
                       connect=args.connect, namespace=args.namespace, out=Path(args.out) if args.out else None,
                       record=args.record,
                       restart=RestartPolicy(max_restarts=args.max_restarts, backoff_s=args.restart_backoff))
        except LaunchError as exc:
            print(f"aca up: FAILED: {exc}", file=sys.stderr)
            return 1
        return 0
    try:
        flight = up(args.scenario, connect=args.connect, namespace=args.namespace, realtime=args.realtime,
                    out=Path(args.out) if args.out else None, record=args.record, secure=args.secure,
                    certs=Path(args.certs) if args.certs else None,
                    restart=RestartPolicy(max_restarts=args.max_restarts, backoff_s=args.restart_backoff))
    except LaunchError as exc:
        print(f"aca up: FAILED: {exc}", file=sys.stderr)
        return 1
    if args.out:
        summary = write_report(Path(args.out), flight.scenario, flight.truths, flight.consumed_commands(),
                               flight.assessments)
        _print_summary(summary, f"{flight.scenario.name}: {len(flight.truths) // len(flight.scenario.vehicles)} "
                                f"ticks over Zenoh", Path(args.out), args.json)
    else:
        summary = summarise(flight.scenario, flight.truths, flight.consumed_commands())
    return _verdict("aca up", flight, 1 if summary["loss_of_separation"] else 0)


def _verdict(verb: str, flight, status: int) -> int:
    """``status``, unless messages the sim cannot have sent came on the run's keys: then the run fails
    (exit 1) saying what was seen, whatever the report says."""
    untrusted = flight.untrustworthy()
    if untrusted is None:
        return status
    print(f"{verb}: FAILED: the report is not evidence of the run: {untrusted}", file=sys.stderr)
    return 1


def cmd_autopilot(args) -> int:
    """The test autopilot flying the scenario's equipped vehicle, its first unequipped one as ADS-B traffic."""
    from uav_aca.services.mavlink import autopilot, link

    scenario = _load(args.scenario)
    _firmware(args, "aca autopilot")
    try:
        config = autopilot.config_from_scenario(scenario, args.vehicle, speed=args.speed,
                                                vehicle_type=args.vehicle_type, firmware=args.firmware)
    except StopIteration:
        sys.exit("aca autopilot: the scenario needs an equipped vehicle with a route and an unequipped intruder")
    conn = link.connect(args.endpoint, link.AUTOPILOT)
    try:
        flight = autopilot.fly(conn, config)
    finally:
        conn.close()
    print(json.dumps({"min_separation_m": flight.min_separation_m, "modes": flight.modes,
                      "collisions": len(flight.collisions), "statustexts": flight.statustexts,
                      "setpoints": len(flight.setpoint_times_s), "cross_track_end_m": flight.cross_track_end_m}))
    return 0 if flight.heard_companion else 1


def cmd_certs(args) -> int:
    """A development CA and one certificate per service identity; with a scenario, the secured configs too."""
    from uav_aca.services.graph import equipped
    from uav_aca.services.secure import identities, make_certs, write_bundle

    scenario = _load(args.scenario) if args.scenario else None
    vehicles = equipped(scenario) if scenario else args.vehicles
    try:
        written = make_certs(args.dir, identities(vehicles), args.router_name)
        if scenario:
            host = args.router_name[0] if args.router_name else "localhost"
            written += write_bundle(args.dir, scenario, args.namespace, [f"tls/0.0.0.0:{args.port}"],
                                    [f"tls/{host}:{args.port}"])
    except (OSError, RuntimeError, ValueError) as exc:
        sys.exit(f"aca certs: {exc}")
    for path in written:
        print(path)
    return 0


def cmd_view(args) -> int:
    """A running namespace, live in the Foxglove app (Foxglove WebSocket protocol)."""
    import threading

    from uav_aca.services.runtime.serve import install_stop_handlers
    from uav_aca.services.runtime.zenoh_bus import ZenohBus
    from uav_aca.services.view import view

    stop = threading.Event()
    install_stop_handlers(stop)
    return view(ZenohBus(_zenoh_config(args)), args.namespace, host=args.host, port=args.port, stop=stop)


def cmd_fuzz(args) -> int:
    """Malformed messages on every key the services of a running stack subscribe to; exit 0 iff each counted them."""
    from uav_aca.services.fuzz import Fuzzer
    from uav_aca.services.runtime.zenoh_bus import ZenohBus

    scenario = _load(args.scenario)
    bus = ZenohBus(_zenoh_config(args))
    try:
        fuzzer = Fuzzer(bus, args.namespace, scenario, seed=args.seed, live=args.realtime)
        fuzzer.run(args.count, args.per_tick)
        ok = fuzzer.wait_counted()
        counted = fuzzer.counted()
    except TimeoutError as exc:
        print(exc, file=sys.stderr)
        return 1
    finally:
        bus.close()
    report = {"sent": fuzzer.sent, "cases_per_s": fuzzer.sent / max(fuzzer.last_sent_s - fuzzer.first_sent_s, 1e-9),
              "counted_as_sent": ok, "services": {}}
    for instance in fuzzer.instances:
        sent, got = fuzzer.expected[instance], counted.get(instance, {})
        lagged = fuzzer.lag_drops(instance, Counter(got))
        report["services"][f"{instance[0]}[{instance[1]}]"] = {
            "sent": sum(sent.values()), "counted": sum(got.values()),
            "caught_up": fuzzer.resyncs(instance), "lag_drops": sum(lagged.values()) if lagged else 0,
            "differ": {r: [sent.get(r, 0), got.get(r, 0)] for r in set(sent) | set(got) if sent.get(r) != got.get(r)}}
    print(json.dumps(report, indent=2))
    return 0 if ok else 1


def cmd_inspect(args) -> int:
    """Channels, schemas, counts, time span and metadata of a recording; or rebuild a damaged one."""
    from uav_aca.services.inspect import RecordingError, format_table, inspect, recover

    try:
        if args.recover:
            result = recover(args.file, args.recover)
            print(json.dumps(result, indent=2))
            return 0
        print(format_table(inspect(args.file)))
    except RecordingError as exc:
        print(f"aca inspect: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # the --recover output
        print(f"aca inspect: {exc.filename}: cannot write: {exc.strerror or exc}", file=sys.stderr)
        return 2
    return 0


def _replay_link(path: str, as_json: bool) -> int:
    """`aca replay --mavlink`: exit 0 when every frame and bus message the edge made is made again, 1 if not."""
    from dataclasses import asdict

    from uav_aca.services.mavlink.replay import replay_link
    from uav_aca.services.replay import ReplayError

    try:
        result = replay_link(path)
    except ReplayError as exc:
        print(f"aca replay: {exc}", file=sys.stderr)
        return 2
    print(f"replayed {result.calls} calls into the MAVLink edge ({result.frames_in} frames in): "
          f"{result.frames_out} frames out and {result.bus_messages} bus messages compared, "
          + ("all identical" if result.identical else f"first difference: {result.first_difference}"))
    if as_json:
        print(json.dumps({**asdict(result), "identical": result.identical}))
    return 0 if result.identical else 1


def cmd_replay(args) -> int:
    """Rerun a recording's services from a stage and classify every output: identical, within ulps, diverged."""
    from uav_aca.services.replay import ReplayError, ReplayRunError, replay

    if args.mavlink:
        return _replay_link(args.file, args.json)
    overrides = [o for item in args.config or [] for o in item.split(",") if o]
    try:
        report = replay(args.file, stage=args.stage, overrides=overrides, in_process=args.in_process,
                        record=args.record, bound_ulp=0.0 if args.strict else args.ulp)
    except ReplayError as exc:
        print(f"aca replay: {exc}", file=sys.stderr)
        return 1 if isinstance(exc, ReplayRunError) else 2
    result = report.to_dict()
    differs = result["platform_differs"]
    print("platform: " + (f"not the recording's ({', '.join(differs)} differ)" if differs
                          else "the recording's (anything but identical output is a determinism fault)"))
    print(f"compared {result['compared']} output messages: {result['identical']} identical, "
          f"{result['within']} equal within {report.bound_ulp:g} ulp (largest {result['max_ulp']:.3g} ulp), "
          f"{result['diverged']} diverged"
          + (f", {result['missing']} not reproduced" if result["missing"] else "")
          + (f", {result['not_recorded']} beyond the recording" if result["not_recorded"] else ""))
    for kind, first in result["first"].items():
        detail = first.get("field") or f"{first['max_ulp']:.3g} ulp"
        print(f"first {kind}: {first['topic']} of {first['vehicle']} at t = {first['stamp_ns'] * 1e-9:.2f} s "
              f"(stamp {first['stamp_ns']}, seq {first.get('seq')}): {detail}")
    print(f"replay {report.result()} to the recording")
    if args.json:
        print(json.dumps(result))
    if overrides:
        return 0  # a divergence was asked for: it is the result
    return 0 if report.equivalent_run else 1


def cmd_bench(args) -> int:
    """One benchmark, or every one in one run and one JSON object (each figure beside its floor)."""
    from uav_aca.services.bench import bench_core
    from uav_aca.services.bench_pipeline import bench_pipeline
    from uav_aca.services.montecarlo.bench import bench_montecarlo
    from uav_aca.services.recorder import bench_recorder

    suites = {
        "core": lambda: bench_core(quick=args.quick),
        "pipeline": lambda: bench_pipeline(ticks=300 if args.quick else 1500),
        "recorder": lambda: bench_recorder(n=20_000 if args.quick else 200_000),
        "montecarlo": lambda: bench_montecarlo(n=40 if args.quick else 2000, n_single=10 if args.quick else 100,
                                               n_services=1 if args.quick else 5),
    }
    if args.suite == "all":
        result = {name: run() for name, run in suites.items()}
    else:
        result = suites[args.suite]()
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0


def _campaign_sensors(args) -> dict:
    """The campaign's ``[sensors]``: the radar measures range rates unless ``--no-range-rate``, over its default
    field of view unless ``--fov-azimuth-deg`` / ``--fov-elevation-deg``."""
    from uav_aca.services.montecarlo.generator import CAMPAIGN_RANGE_RATE_STD_MPS

    sensors = {"kind": args.sensors}
    if args.sensors == "radar" and not args.no_range_rate:
        sensors["range_rate_std_mps"] = (CAMPAIGN_RANGE_RATE_STD_MPS if args.range_rate_std_mps is None
                                         else args.range_rate_std_mps)
    for field in ("fov_azimuth_deg", "fov_elevation_deg"):
        if getattr(args, field) is not None:
            sensors[field] = getattr(args, field)
    return sensors


def cmd_montecarlo(args) -> int:
    """A campaign of generated encounters, flown unequipped and equipped; the risk ratio and what it cost."""
    import msgspec

    from uav_aca.services.montecarlo import campaign

    if args.sensors != "radar" and (args.fov_azimuth_deg, args.fov_elevation_deg) != (None, None):
        print("aca montecarlo: invalid options: a field of view is the radar's (--sensors radar)", file=sys.stderr)
        return 2
    try:  # convert, not construct: constructing a Struct checks no constraint
        config = msgspec.convert({
            "n": args.n, "seed": args.seed, "batch_size": args.batch_size,
            "nmac_horizontal_m": args.nmac_horizontal_m, "nmac_vertical_m": args.nmac_vertical_m,
            "well_clear": args.well_clear,
            "encounters": {"model": args.model, "sensors": _campaign_sensors(args), "max_intruders": args.intruders,
                           "manoeuvring_fraction": args.manoeuvring}}, campaign.CampaignConfig)
    except msgspec.ValidationError as exc:
        print(f"aca montecarlo: invalid options: {exc}", file=sys.stderr)
        return 2
    results, elapsed = campaign.run(config, scheduler=args.scheduler, workers=args.workers,
                                    progress=not args.no_progress)
    summary = campaign.report(config, results, elapsed)
    if args.dump:
        campaign.dump(config, results, Path(args.dump))
    if args.plots:
        campaign.plots(results, summary, Path(args.plots))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    print(campaign.format_report(summary))
    return 0


def cmd_encounter_model(args) -> int:
    """The start geometry of an encounter model's encounters, plotted (nothing flies)."""
    import msgspec

    from uav_aca.services.montecarlo import generator, model_plot

    try:
        config = msgspec.convert({"model": args.model, "max_intruders": args.intruders}, generator.GeneratorConfig)
    except msgspec.ValidationError as exc:
        print(f"aca encounter-model: invalid options: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(model_plot.plot(config, args.seed, args.n, Path(args.plot)), indent=2))
    return 0


def cmd_two_equipped(args) -> int:
    """The two-equipped campaign class: NMAC and induced LoS without coordination, implicit and explicit."""
    from uav_aca.schemas.scenario import Adsb
    from uav_aca.services.montecarlo import cooperative

    if args.n < 1 or args.workers < 1 or not 0 <= args.position_std_m < 1e4 or not 0 <= args.velocity_std_mps < 1e3:
        print("aca two-equipped: invalid options: --n and --workers must be >= 1, the position sigma in [0, 1e4) m, "
              "the velocity sigma in [0, 1e3) m/s", file=sys.stderr)
        return 2
    rows = []
    with open(args.rows, "w") if args.rows else contextlib.nullcontext() as out:
        sensors = Adsb(position_std_m=args.position_std_m, velocity_std_mps=args.velocity_std_mps)
        for row in cooperative.run(args.n, args.seed, args.workers, sensors, args.third_aircraft):
            rows.append(row)
            if out:
                print(json.dumps(row), file=out, flush=True)
    summary = cooperative.summary(rows)
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    print(cooperative.format_report(summary))
    return 0


def parser() -> argparse.ArgumentParser:
    from uav_aca.services.provenance import ULP_BOUND

    p = argparse.ArgumentParser(prog="aca", description="UAV detect-and-avoid against non-cooperative intruders.")
    sub = p.add_subparsers(dest="verb", required=True)

    s = sub.add_parser("demo", help="the paper's encounter with the noisy radar, over Zenoh, one process per service")
    s.add_argument("--out", default="out/demo", help="output directory (default: out/demo)")
    s.add_argument("--record", default="recordings/demo-paper-radar.mcap",
                   help="the recording (default: recordings/demo-paper-radar.mcap)")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("simulate", help="fly a scenario in-process; write summary, trajectory and figures")
    s.add_argument("scenario", help="scenario TOML file")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--json", action="store_true", help="print the summary as JSON instead of text")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("encounters", help="batch conflict prediction and resolution, JSON Lines in and out")
    s.add_argument("file", help="input JSON Lines file, - for stdin")
    s.set_defaults(func=cmd_encounters)

    s = sub.add_parser("montecarlo", help="a Monte Carlo campaign: risk ratio, losses of separation, route cost")
    s.add_argument("--n", type=int, default=1000, help="encounters (default: 1000)")
    s.add_argument("--seed", type=int, default=0, help="campaign seed: encounter i is a function of (seed, i)")
    s.add_argument("--sensors", default="radar", choices=["perfect", "radar", "adsb"],
                   help="sensor model of the equipped UAV (default: radar)")
    s.add_argument("--range-rate-std-mps", type=float, default=None, metavar="SIGMA",
                   help="the radar's Doppler range-rate sigma, m/s (default: 1.0, the campaign's pulse-Doppler "
                        "radar; 'aca montecarlo --no-range-rate' flies the radar without range rates)")
    s.add_argument("--no-range-rate", action="store_true", help="a radar without range rates (before the Doppler)")
    s.add_argument("--fov-azimuth-deg", type=float, metavar="DEG",
                   help="the radar's field of view either side of the heading, deg (default: 110; 180 sees behind)")
    s.add_argument("--fov-elevation-deg", type=float, metavar="DEG",
                   help="the radar's field of view above and below the horizontal, deg (default: 30; 90 sees all)")
    s.add_argument("--intruders", type=int, default=3, help="up to this many intruders per encounter (default: 3)")
    s.add_argument("--model", default="uncorrelated", choices=["uncorrelated", "classes"],
                   help="encounter model (default: uncorrelated; classes: the generator before issue 14)")
    s.add_argument("--manoeuvring", type=float, default=0.3,
                   help="fraction of manoeuvring intruders (default: 0.3)")
    s.add_argument("--nmac-horizontal-m", type=float, default=152.4, help="NMAC horizontal radius (default: 500 ft)")
    s.add_argument("--nmac-vertical-m", type=float, default=30.48, help="NMAC vertical half height (default: 100 ft)")
    s.add_argument("--well-clear", default="do365_noncoop", metavar="PRESET",
                   help="the DAA well-clear preset LoDWC is judged by: do365_phase1, do365_noncoop (default), sUAS")
    s.add_argument("--batch-size", type=int, default=250, help="encounters per task (default: 250)")
    s.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler to run on (default: a local cluster)")
    s.add_argument("--workers", type=int, help="local cluster worker processes (default: one per core)")
    s.add_argument("--json", metavar="OUT", help="also write the report as JSON here")
    s.add_argument("--dump", metavar="DIR", help="write every encounter as a scenario TOML and results.jsonl")
    s.add_argument("--plots", metavar="DIR", help="write the figures here")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_montecarlo)

    s = sub.add_parser("encounter-model", help="plot an encounter model's start range, time to CPA, bearing, elevation")
    s.add_argument("--n", type=int, default=2000, help="encounters (default: 2000)")
    s.add_argument("--seed", type=int, default=0, help="campaign seed")
    s.add_argument("--model", default="uncorrelated", choices=["uncorrelated", "classes"], help="encounter model")
    s.add_argument("--intruders", type=int, default=3, help="up to this many intruders per encounter (default: 3)")
    s.add_argument("--plot", required=True, metavar="FILE.png", help="the figure")
    s.set_defaults(func=cmd_encounter_model)

    s = sub.add_parser("two-equipped", help="two equipped UAVs (ADS-B): no coordination, the implicit rule, explicit")
    s.add_argument("--n", type=int, default=200, help="encounters (default: 200)")
    s.add_argument("--seed", type=int, default=0, help="campaign seed: encounter i is a function of (seed, i)")
    s.add_argument("--workers", type=int, default=1, help="worker processes (default: 1)")
    s.add_argument("--position-std-m", type=float, default=10.0, help="ADS-B position sigma per axis (default: 10)")
    s.add_argument("--velocity-std-mps", type=float, default=0.5, help="ADS-B velocity sigma per axis (default: 0.5)")
    s.add_argument("--third-aircraft", action="store_true",
                   help="each pair also meets an unequipped, non-cooperative third aircraft near a's closest approach")
    s.add_argument("--rows", metavar="OUT", help="write each encounter's results here as it is flown (JSON Lines)")
    s.add_argument("--json", metavar="OUT", help="also write the report as JSON here")
    s.set_defaults(func=cmd_two_equipped)

    s = sub.add_parser("schemas", help="write the JSON Schema of every message and input type")
    s.add_argument("dir", help="output directory")
    s.set_defaults(func=cmd_schemas)

    s = sub.add_parser("up", help="run the whole stack, one process per service, over Zenoh")
    s.add_argument("scenario", help="scenario TOML file")
    s.add_argument("--connect", help="Zenoh router endpoint to use instead of starting one")
    s.add_argument("--namespace", default="aca", help="key-expression namespace (default: aca)")
    s.add_argument("--realtime", action="store_true", help="pace the sim on the wall clock instead of lockstep")
    s.add_argument("--out", help="write summary.json, trajectory.csv, figures and logs here")
    s.add_argument("--json", action="store_true", help="print the summary as JSON instead of text")
    s.add_argument("--record", metavar="FILE.mcap",
                   help="record every message of the run (with --mavlink: and every MAVLink message in and out)")
    s.add_argument("--secure", action="store_true",
                   help="TLS with mutual authentication and the router's access control (deploy/secure/)")
    s.add_argument("--certs", metavar="DIR", help="with --secure: certificates from `aca certs` (default: made in --out)")
    s.add_argument("--max-restarts", type=int, default=3, metavar="N",
                   help="restart a process that exits at most N times, then fail the run (default: 3)")
    s.add_argument("--restart-backoff", type=float, default=0.5, metavar="S",
                   help="wait S seconds before a process's first restart, doubled for each further one (default: 0.5)")
    s.add_argument("--mavlink", metavar="ENDPOINT",
                   help="fly an autopilot's vehicle over MAVLink in place of the sim (udpin:0.0.0.0:14550, ...)")
    s.add_argument("--vehicle", help="with --mavlink: the equipped vehicle the autopilot flies")
    s.add_argument("--vehicle-type", choices=["copter", "plane"], default="copter",
                   help="with --mavlink: copter (ArduCopter GUIDED velocity setpoints) or plane (ArduPlane "
                        "GUIDED attitude targets: the guidance law's bank and pitch rate)")
    s.add_argument("--firmware", choices=["ardupilot", "px4"], default="ardupilot",
                   help="with --mavlink: whose modes the edge commands: ardupilot (GUIDED/AUTO/LOITER, default) or "
                        "px4 (OFFBOARD/AUTO.MISSION/AUTO.LOITER; copter only)")
    s.add_argument("--stale-after", type=float, default=2.0, metavar="S",
                   help="with --mavlink: no GLOBAL_POSITION_INT for S seconds is a lost link (default: 2)")
    s.set_defaults(func=cmd_up)

    s = sub.add_parser("autopilot", help="a test MAVLink autopilot (copter or plane) flying a scenario with ADS-B "
                                         "traffic")
    s.add_argument("scenario", help="scenario TOML file with an origin")
    s.add_argument("--endpoint", default="udpout:127.0.0.1:14550", help="pymavlink connection string")
    s.add_argument("--vehicle", help="the equipped vehicle it flies (default: the only one)")
    s.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default: 1)")
    s.add_argument("--vehicle-type", choices=["copter", "plane"], default="copter",
                   help="an ArduCopter-like copter (default) or an ArduPlane-like plane (the point-mass model)")
    s.add_argument("--firmware", choices=["ardupilot", "px4"], default="ardupilot",
                   help="ArduPilot's modes (default) or PX4's (copter only: OFFBOARD with its setpoint rules)")
    s.set_defaults(func=cmd_autopilot)

    s = sub.add_parser("certs", help="a development CA and one certificate per service identity (aca up --secure)")
    s.add_argument("dir", help="directory for the CA, the certificates and keys (and, with --scenario, the configs)")
    who = s.add_mutually_exclusive_group(required=True)
    who.add_argument("--scenario", help="scenario TOML: its equipped vehicles; also write the router's config "
                                        "(access control from the graph) and one client config per identity")
    who.add_argument("--vehicles", nargs="+", metavar="ID", help="equipped vehicle ids (certificates only)")
    s.add_argument("--namespace", default="aca", help="key-expression namespace of the access control (default: aca)")
    s.add_argument("--router-name", action="append", default=[], metavar="HOST",
                   help="a host name or address clients reach the router by (repeatable; the first is what the "
                        "client configs connect to; localhost and 127.0.0.1 are always valid)")
    s.add_argument("--port", type=int, default=7447, help="the router's TLS port (default: 7447)")
    s.set_defaults(func=cmd_certs)

    s = sub.add_parser("view", help="bridge a running namespace to the Foxglove app, live (WebSocket)")
    s.add_argument("--zenoh", help="Zenoh JSON5 config file")
    s.add_argument("--connect", help="Zenoh endpoint to connect to (default: tcp/127.0.0.1:7447)")
    s.add_argument("--listen", help="Zenoh endpoint to listen on (peer mode)")
    s.add_argument("--namespace", default="aca", help="key-expression namespace (default: aca)")
    s.add_argument("--host", default="127.0.0.1", help="WebSocket host (default: 127.0.0.1)")
    s.add_argument("--port", type=int, default=8765, help="WebSocket port (default: 8765)")
    s.set_defaults(func=cmd_view)

    s = sub.add_parser("fuzz", help="malformed messages on every key of a running stack; exit 0 iff all counted")
    s.add_argument("scenario", help="the scenario the stack flies (its graph says who subscribes to what)")
    s.add_argument("--zenoh", help="Zenoh JSON5 config file")
    s.add_argument("--connect", help="Zenoh endpoint to connect to (default: tcp/127.0.0.1:7447)")
    s.add_argument("--listen", help="Zenoh endpoint to listen on (peer mode)")
    s.add_argument("--namespace", default="aca", help="key-expression namespace (default: aca)")
    s.add_argument("--count", type=int, default=10_000, help="messages to send (default: 10000)")
    s.add_argument("--per-tick", type=float, default=8.0, help="messages per tick of the sim (default: 8)")
    s.add_argument("--seed", type=int, default=0, help="seed of the cases (default: 0)")
    s.add_argument("--realtime", action="store_true", help="the stack runs in real time (aca up --realtime)")
    s.set_defaults(func=cmd_fuzz)

    s = sub.add_parser("inspect", help="what a recording holds; --recover rebuilds one whose recorder was killed")
    s.add_argument("file", help="MCAP recording")
    s.add_argument("--recover", metavar="OUT.mcap", help="write the recoverable part of FILE as a valid recording")
    s.set_defaults(func=cmd_inspect)

    s = sub.add_parser("replay", help="rerun a recording's services and compare every output")
    s.add_argument("file", help="MCAP recording")
    s.add_argument("--from", dest="stage", default="truth", choices=["truth", "detections", "tracks", "assessment"],
                   help="recorded stage to feed (default: truth, so perception onward reruns)")
    s.add_argument("--config", action="append", metavar="OVERRIDES",
                   help="scenario overrides, e.g. reserve.extra_m=50 (comma-separated or repeated)")
    s.add_argument("--in-process", action="store_true", help="run the services on the memory bus")
    s.add_argument("--record", metavar="OUT.mcap", help="record the replay")
    s.add_argument("--ulp", type=float, default=ULP_BOUND,
                   help=f"float tolerance in ulps for 'equal within' (default {ULP_BOUND:g})")
    s.add_argument("--strict", action="store_true", help="identical bytes only (--ulp 0)")
    s.add_argument("--json", action="store_true", help="also print the report as JSON")
    s.add_argument("--mavlink", action="store_true",
                   help="a recording of `aca up --mavlink --record`: its link through the MAVLink edge's core again")
    s.set_defaults(func=cmd_replay)

    s = sub.add_parser("service", help="run one service of one vehicle in this process")
    s.add_argument("name", choices=["sim", "perception", "estimation", "conflict", "avoidance", "viz", "recorder",
                                    "mavlink"])
    s.add_argument("--vehicle", help="the equipped vehicle this service belongs to (not for sim, recorder)")
    s.add_argument("--scenario", help="scenario TOML file (the recorder attaches it to the recording)")
    s.add_argument("--out", help="recorder only: the MCAP file to write")
    s.add_argument("--wait-recorder", action="store_true", help="sim only: start once a recorder listens too")
    s.add_argument("--zenoh", help="Zenoh JSON5 config file")
    s.add_argument("--connect", help="Zenoh endpoint to connect to (default: tcp/127.0.0.1:7447)")
    s.add_argument("--listen", help="Zenoh endpoint to listen on: peer mode, direct links to other peers")
    s.add_argument("--namespace", default="aca", help="key-expression namespace (default: aca)")
    s.add_argument("--realtime", action="store_true", help="sim only: pace on the wall clock")
    s.add_argument("--endpoint", help="mavlink only: the autopilot's pymavlink connection string")
    s.add_argument("--record", metavar="FILE.mcap",
                   help="mavlink only: record the namespace and the link (decoded and raw) to FILE")
    s.add_argument("--stale-after", type=float, default=2.0, metavar="S",
                   help="mavlink only: no GLOBAL_POSITION_INT for S seconds is a lost link (default: 2)")
    s.add_argument("--vehicle-type", choices=["copter", "plane"], default="copter",
                   help="mavlink only: copter (velocity setpoints) or plane (attitude targets)")
    s.add_argument("--firmware", choices=["ardupilot", "px4"], default="ardupilot",
                   help="mavlink only: whose modes the edge commands (px4: copter only)")
    s.set_defaults(func=cmd_service)

    s = sub.add_parser("router", help="run a Zenoh router")
    s.add_argument("--listen", help="endpoint to listen on (default: the --zenoh file's, else tcp/127.0.0.1:7447)")
    s.add_argument("--zenoh", help="Zenoh JSON5 config file")
    s.set_defaults(func=cmd_router)

    s = sub.add_parser("bench", help="benchmarks")
    s.add_argument("suite", nargs="?", default="all", choices=["all", "core", "pipeline", "recorder", "montecarlo"],
                   help="which benchmark (default: all of them, in one run)")
    s.add_argument("--json", action="store_true", help="one JSON object on one line")
    s.add_argument("--quick", action="store_true", help="small sizes, for a smoke test")
    s.set_defaults(func=cmd_bench)
    return p


TRACEBACK_ENV = "ACA_TRACEBACK"
"""Set (to anything) to see the traceback of an unexpected error instead of its one line."""


def main(argv: list[str] | None = None) -> int:
    """Run one verb. Each verb reports the errors it expects as one line (exit 2 for bad input, 1 for a
    failed run); anything else is a bug, still one line and exit 1 unless ``ACA_TRACEBACK`` is set."""
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except Exception as exc:
        if os.environ.get(TRACEBACK_ENV):
            raise
        reason = str(exc).strip().splitlines()[:1]
        print(f"aca {args.verb}: internal error: {type(exc).__name__}{': ' + reason[0] if reason else ''} "
              f"({TRACEBACK_ENV}=1 shows the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
