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
    return write_report(out, scenario, flight.truths, flight.commands)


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


def cmd_bench(args) -> int:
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

    s = sub.add_parser("bench", help="benchmarks")
    s.add_argument("suite", choices=["core"], help="which benchmark")
    s.add_argument("--json", action="store_true", help="one JSON object on one line")
    s.add_argument("--quick", action="store_true", help="small sizes, for a smoke test")
    s.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
