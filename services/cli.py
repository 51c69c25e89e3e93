"""The `aca` command line: one verb per job (see README, "Command line")."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def scenarios_dir() -> Path:
    """The shipped scenarios: ./deploy/scenarios if run from a checkout, else the package's checkout."""
    here = Path.cwd() / "deploy" / "scenarios"
    return here if here.is_dir() else REPO_ROOT / "deploy" / "scenarios"


def _load(path: str):
    from schemas import ScenarioError, load_scenario

    try:
        return load_scenario(Path(path))
    except (OSError, ScenarioError) as exc:
        sys.exit(f"aca: {exc}")


def cmd_schemas(args) -> int:
    from schemas import write_schemas

    for path in write_schemas(Path(args.dir)):
        print(path)
    return 0


def cmd_encounters(args) -> int:
    from services.encounters import run

    if args.file == "-":
        return run(sys.stdin.buffer, sys.stdout.buffer)
    with open(args.file, "rb") as f:
        return run(f, sys.stdout.buffer)


def _fly_and_report(scenario, out: Path) -> dict:
    from services.report import write_report
    from services.simulate import fly

    flight = fly(scenario)
    return write_report(out, scenario, flight.truths, flight.consumed_commands())


def cmd_simulate(args) -> int:
    scenario = _load(args.scenario)
    summary = _fly_and_report(scenario, Path(args.out))
    print(json.dumps(summary, indent=2))
    return 1 if summary["loss_of_separation"] else 0


def cmd_demo(args) -> int:
    """Fly every shipped scenario in-process and print one line each."""
    out = Path(args.out)
    paths = sorted(scenarios_dir().glob("*.toml"))
    if not paths:
        sys.exit(f"aca: no scenarios in {scenarios_dir()}")
    print(f"{'scenario':<22}{'min sep (m)':>12}{'S (m)':>8}{'LoS':>6}{'max roll (deg)':>16}"
          f"{'max q (deg/s)':>15}{'rejoined':>10}")
    failed = False
    for path in paths:
        scenario = _load(str(path))
        s = _fly_and_report(scenario, out / scenario.name)
        rejoined = all(v["rejoined_route"] for v in s["vehicles"].values())
        failed |= s["loss_of_separation"] or not rejoined or not s["commands_within_limits"]
        print(f"{scenario.name:<22}{s['min_separation_m']:>12.1f}{s['separation_minimum_m']:>8.0f}"
              f"{'yes' if s['loss_of_separation'] else 'no':>6}{s['max_abs_roll_cmd_deg']:>16.1f}"
              f"{s['max_abs_pitch_rate_cmd_dps']:>15.2f}{'yes' if rejoined else 'no':>10}")
    print(f"summaries, trajectories and figures in {out}/<scenario>/")
    return 1 if failed else 0


def _zenoh_config(args):
    """Client of the router at --connect (default: local), or the --zenoh file as written."""
    from services.runtime.zenoh_bus import DEFAULT_ROUTER, zenoh_config

    connect = [args.connect] if args.connect else (None if args.zenoh else [DEFAULT_ROUTER])
    return zenoh_config(mode=None if args.zenoh else "client", connect=connect, file=args.zenoh)


def cmd_service(args) -> int:
    """One service of one vehicle in this process, until SIGINT/SIGTERM (the sim: until its last tick)."""
    import threading

    from services.graph import WORLD, instances, make_core
    from services.runtime.serve import install_stop_handlers, serve
    from services.runtime.zenoh_bus import ZenohBus

    scenario = _load(args.scenario)
    vehicle = args.vehicle or WORLD
    try:
        core = make_core(args.name, scenario, vehicle)
    except ValueError as exc:
        sys.exit(f"aca service: {exc}")
    stop = threading.Event()
    install_stop_handlers(stop)
    wait_for = set(instances(scenario)) - {("sim", WORLD)} if args.name == "sim" else set()
    return serve(core, ZenohBus(_zenoh_config(args)), args.namespace, wait_for=wait_for,
                 realtime=args.realtime, dt_ns=round(scenario.dt_s * 1e9), stop=stop)


def cmd_router(args) -> int:
    """A Zenoh router (Zenoh's own router mode) until SIGINT/SIGTERM."""
    import threading

    import zenoh

    from services.runtime.serve import install_stop_handlers
    from services.runtime.zenoh_bus import zenoh_config

    stop = threading.Event()
    install_stop_handlers(stop)
    session = zenoh.open(zenoh_config(mode="router", listen=[args.listen], file=args.zenoh))
    try:
        print(f"aca router: listening on {args.listen}", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0


def cmd_up(args) -> int:
    from services.launch import LaunchError, up
    from services.report import write_report

    try:
        flight = up(args.scenario, connect=args.connect, namespace=args.namespace, realtime=args.realtime,
                    out=Path(args.out) if args.out else None)
    except LaunchError as exc:
        print(f"aca up: FAILED: {exc}", file=sys.stderr)
        return 1
    if args.out:
        summary = write_report(Path(args.out), flight.scenario, flight.truths, flight.consumed_commands())
        print(json.dumps(summary, indent=2))
        return 1 if summary["loss_of_separation"] else 0
    return 0


def cmd_bench(args) -> int:
    if args.suite == "pipeline":
        from services.bench_pipeline import bench_pipeline

        result = bench_pipeline(ticks=300 if args.quick else 1500)
    else:
        from services.bench import bench_core

        result = bench_core(quick=args.quick)
    if args.json:
        print(json.dumps(result))
    else:
        print(json.dumps(result, indent=2))
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="aca", description="UAV detect-and-avoid against non-cooperative intruders.")
    sub = p.add_subparsers(dest="verb", required=True)

    s = sub.add_parser("demo", help="fly every shipped scenario and print the safety figures")
    s.add_argument("--out", default="out/demo", help="output directory (default: out/demo)")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("simulate", help="fly a scenario in-process; write summary, trajectory and figures")
    s.add_argument("scenario", help="scenario TOML file")
    s.add_argument("--out", required=True, help="output directory")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("encounters", help="batch conflict prediction and resolution, JSON Lines in and out")
    s.add_argument("file", help="input JSON Lines file, - for stdin")
    s.set_defaults(func=cmd_encounters)

    s = sub.add_parser("schemas", help="write the JSON Schema of every message and input type")
    s.add_argument("dir", help="output directory")
    s.set_defaults(func=cmd_schemas)

    s = sub.add_parser("up", help="run the whole stack, one process per service, over Zenoh")
    s.add_argument("scenario", help="scenario TOML file")
    s.add_argument("--connect", help="Zenoh router endpoint to use instead of starting one")
    s.add_argument("--namespace", default="aca", help="key-expression namespace (default: aca)")
    s.add_argument("--realtime", action="store_true", help="pace the sim on the wall clock instead of lockstep")
    s.add_argument("--out", help="write summary.json, trajectory.csv, figures and logs here")
    s.set_defaults(func=cmd_up)

    s = sub.add_parser("service", help="run one service of one vehicle in this process")
    s.add_argument("name", choices=["sim", "perception", "estimation", "conflict", "avoidance"])
    s.add_argument("--vehicle", help="the equipped vehicle this service belongs to (not for sim)")
    s.add_argument("--scenario", required=True, help="scenario TOML file")
    s.add_argument("--zenoh", help="Zenoh JSON5 config file")
    s.add_argument("--connect", help="Zenoh endpoint to connect to (default: tcp/127.0.0.1:7447)")
    s.add_argument("--namespace", default="aca", help="key-expression namespace (default: aca)")
    s.add_argument("--realtime", action="store_true", help="sim only: pace on the wall clock")
    s.set_defaults(func=cmd_service)

    s = sub.add_parser("router", help="run a Zenoh router")
    s.add_argument("--listen", default="tcp/127.0.0.1:7447", help="endpoint to listen on")
    s.add_argument("--zenoh", help="Zenoh JSON5 config file")
    s.set_defaults(func=cmd_router)

    s = sub.add_parser("bench", help="benchmarks")
    s.add_argument("suite", choices=["core", "pipeline"], help="which benchmark")
    s.add_argument("--json", action="store_true", help="one JSON object on one line")
    s.add_argument("--quick", action="store_true", help="small sizes, for a smoke test")
    s.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
