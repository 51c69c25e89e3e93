"""Summary, trajectory table and the paper's Figure 11 from a flight's messages.

Works on messages only (truth states and avoidance commands), so the same
report comes from an in-process run, a distributed run or a recording.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uav_aca.schemas import AvoidanceCommand, ConflictAssessment, Cylinder, Scenario, VehicleState, crc32_of
from uav_aca.services.kernels.route import planned_path

FIGURES = ("trajectory.png", "separation.png", "roll_command.png", "pitch_rate_command.png")


@dataclass
class Series:
    """One vehicle's truth over time (rows = ticks)."""

    t_s: np.ndarray
    position: np.ndarray
    velocity: np.ndarray


def vehicle_series(truths: list[VehicleState]) -> dict[str, Series]:
    by_vehicle: dict[str, list[VehicleState]] = {}
    for t in truths:
        by_vehicle.setdefault(t.vehicle, []).append(t)
    return {
        vid: Series(
            t_s=np.array([m.header.stamp_ns for m in msgs]) * 1e-9,
            position=np.array([m.position for m in msgs]),
            velocity=np.array([m.velocity for m in msgs]),
        )
        for vid, msgs in by_vehicle.items()
    }


def command_series(commands: list[AvoidanceCommand]) -> dict[str, list[AvoidanceCommand]]:
    out: dict[str, list[AvoidanceCommand]] = {}
    for c in commands:
        out.setdefault(c.vehicle, []).append(c)
    return out


def separations(scenario: Scenario, series: dict[str, Series]):
    """Separation of every equipped vehicle from every other, on their common ticks.

    With no equipped vehicle (an unequipped baseline), every pair counts.
    Returns ``{(own, other): (t_s, distance_m, lost)}`` where ``lost`` marks
    ticks inside the protected volume (sphere, or cylinder when configured).
    """
    volume = scenario.separation.volume
    s = scenario.separation.minimum_m
    ids = [v.id for v in scenario.vehicles]
    owners = [v.id for v in scenario.vehicles if v.equipped] or ids
    out = {}
    for own in owners:
        for other in ids:
            if other == own or (other, own) in out:
                continue
            a, b = series[own], series[other]
            n = min(len(a.t_s), len(b.t_s))
            d = b.position[:n] - a.position[:n]
            dist = np.linalg.norm(d, axis=1)
            if isinstance(volume, Cylinder):
                lost = (np.linalg.norm(d[:, :2], axis=1) < s) & (np.abs(d[:, 2]) < volume.half_height_m)
            else:
                lost = dist < s
            out[(own, other)] = (a.t_s[:n], dist, lost)
    return out


def planned_points(scenario: Scenario, vehicle: str) -> np.ndarray:
    """The planned path's vertices: start, waypoints, then straight on."""
    spec = next(v for v in scenario.vehicles if v.id == vehicle)
    return np.vstack([spec.position, planned_path(spec.position, spec.velocity, spec.route)])


def route_deviation_m(scenario: Scenario, vehicle: str, position: np.ndarray) -> np.ndarray:
    """Distance of each position from the planned path (start, waypoints, then straight on)."""
    pts = planned_points(scenario, vehicle)
    best = np.full(len(position), np.inf)
    for a, b in zip(pts[:-1], pts[1:]):
        ab = b - a
        length2 = ab @ ab
        if length2 == 0:
            continue
        s = np.clip((position - a) @ ab / length2, 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(position - (a + s[:, None] * ab), axis=1))
    return best


def flown(scenario: Scenario, vehicle: str, truths: list[VehicleState], commands: list[AvoidanceCommand]) -> dict:
    """What ``vehicle`` flew against what it was commanded: peak bank and flight-path rate (from its truths) and
    the RMS of bank error and flight-path-rate error over the ticks it flew a command.

    A tick's error pairs the command flown into a truth (``command_crc32``) with that truth: the bank command
    (within the roll limit) minus the bank, the pitch-rate command (the guidance law's rate of the flight
    path) minus the flight path's change over the tick per second. The errors include the response lag,
    which the point mass has by design (``roll_tau_s``) and a flight model by its physics.
    """
    by_crc = {crc32_of(c): c for c in commands if c.vehicle == vehicle}
    own = [t for t in truths if t.vehicle == vehicle]
    dt = scenario.dt_s
    roll_max = math.radians(scenario.limits.roll_max_deg)
    rate = [(b.flight_path_rad - a.flight_path_rad) / dt for a, b in zip(own, own[1:])]
    pairs = [(by_crc[b.command_crc32], b, r) for b, r in zip(own[1:], rate) if b.command_crc32 in by_crc]
    roll_err = [min(max(c.roll_cmd_rad, -roll_max), roll_max) - b.roll_rad for c, b, _ in pairs]
    rate_err = [c.pitch_rate_cmd_radps - r for c, _, r in pairs]

    def rms(x):
        return math.degrees(math.sqrt(sum(e * e for e in x) / len(x))) if x else 0.0

    return {"max_abs_roll_deg": math.degrees(max((abs(t.roll_rad) for t in own), default=0.0)),
            "max_abs_flight_path_rate_dps": math.degrees(max((abs(r) for r in rate), default=0.0)),
            "roll_error_rms_deg": rms(roll_err), "pitch_rate_error_rms_dps": rms(rate_err)}


def summarise(scenario: Scenario, truths: list[VehicleState], commands: list[AvoidanceCommand]) -> dict:
    """The run's safety and manoeuvre figures (see README, `aca simulate`)."""
    series = vehicle_series(truths)
    seps = separations(scenario, series)
    cpa = closest_approach(seps)
    min_sep, min_pair, min_t = (cpa[3], list(cpa[0]), cpa[2]) if cpa else (math.inf, None, None)
    lost = any(bool(lost_mask.any()) for _, _, lost_mask in seps.values())
    lim = scenario.limits
    by_vehicle = command_series(commands)
    roll = np.array([abs(c.roll_cmd_rad) for c in commands]) if commands else np.zeros(1)
    pitch = np.array([abs(c.pitch_rate_cmd_radps) for c in commands]) if commands else np.zeros(1)
    vehicles = {}
    for vid, cmds in by_vehicle.items():
        dev = route_deviation_m(scenario, vid, series[vid].position)
        modes = [c.mode for c in cmds]
        dt = scenario.dt_s
        vehicles[vid] = {
            "max_route_deviation_m": float(dev.max()),
            "final_route_deviation_m": float(dev[-1]),
            "final_mode": modes[-1],
            "rejoined_route": bool(dev[-1] < scenario.guidance.rejoin_cross_track_m and modes[-1] == "nominal"),
            "time_in_mode_s": {m: modes.count(m) * dt for m in sorted(set(modes))},
            "first_avoidance_s": next((c.header.stamp_ns * 1e-9 for c in cmds if c.mode != "nominal"), None),
            "max_deviation_mps": float(max(c.deviation_mps for c in cmds)),
            "dynamics": next(v.dynamics for v in scenario.vehicles if v.id == vid),
            **flown(scenario, vid, truths, cmds),
        }
    max_roll_deg = math.degrees(float(roll.max()))
    max_pitch_dps = math.degrees(float(pitch.max()))
    return {
        "scenario": scenario.name,
        "duration_s": scenario.duration_s,
        "dt_s": scenario.dt_s,
        "separation_minimum_m": scenario.separation.minimum_m,
        "min_separation_m": min_sep,
        "min_separation_pair": min_pair,
        "min_separation_t_s": min_t,
        "loss_of_separation": lost,
        "max_abs_roll_cmd_deg": max_roll_deg,
        "max_abs_pitch_rate_cmd_dps": max_pitch_dps,
        "roll_limit_deg": lim.roll_max_deg,
        "pitch_rate_limit_dps": lim.pitch_rate_max_dps,
        "commands_within_limits": bool(max_roll_deg <= lim.roll_max_deg + 1e-9
                                       and max_pitch_dps <= lim.pitch_rate_max_dps + 1e-9),
        "vehicles": vehicles,
    }


def write_trajectory_csv(path: Path, truths: list[VehicleState], commands: list[AvoidanceCommand]) -> None:
    """One row per vehicle per tick; the equipped rows carry the mode and commands of that tick."""
    cmd = {(c.vehicle, c.header.stamp_ns): c for c in commands}
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "vehicle", "x", "y", "z", "vx", "vy", "vz", "mode", "roll_cmd_rad",
                    "pitch_rate_cmd_radps", "speed_cmd_mps", "cmd_vx", "cmd_vy", "cmd_vz"])
        for t in truths:
            c = cmd.get((t.vehicle, t.header.stamp_ns))
            extra = ([c.mode, repr(c.roll_cmd_rad), repr(c.pitch_rate_cmd_radps), repr(c.speed_cmd_mps),
                      *map(repr, c.velocity)] if c else [""] * 7)
            w.writerow([repr(t.header.stamp_ns * 1e-9), t.vehicle, *map(repr, t.position),
                        *map(repr, t.velocity), *extra])


ENCOUNTER_WINDOW_S = 40.0
"""The plan view shows this long either side of the closest approach (at equal scale: a manoeuvre of a
few hundred metres is lost on a route of many kilometres)."""


def closest_approach(seps: dict) -> tuple[tuple[str, str], int, float, float] | None:
    """``(pair, tick index, t_s, distance_m)`` of the smallest separation in ``seps`` (:func:`separations`;
    the first pair of equals); None without a pair."""
    best = None
    for pair, (t, dist, _) in seps.items():
        k = int(np.argmin(dist))
        if best is None or dist[k] < best[3]:
            best = (pair, k, float(t[k]), float(dist[k]))
    return best


def _legend_outside(ax) -> None:
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize="small")


def write_figures(out: Path, scenario: Scenario, truths: list[VehicleState], commands: list[AvoidanceCommand]) -> None:
    """Figure 11 (a)-(d): paths (plan view at equal scale around the encounter, altitude profile),
    separation with its minimum, roll command, pitch-rate command."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = vehicle_series(truths)
    seps = separations(scenario, series)
    (own, other), k, t_min, d_min = closest_approach(seps)
    s_m = scenario.separation.minimum_m
    fig, (plan, profile) = plt.subplots(1, 2, figsize=(12, 5.5), gridspec_kw={"width_ratios": [1.1, 1.0]})
    window = {vid: np.abs(sr.t_s - t_min) <= ENCOUNTER_WINDOW_S for vid, sr in series.items()}
    for vid, sr in series.items():
        line, = plan.plot(sr.position[window[vid], 0], sr.position[window[vid], 1], label=vid)
        if any(v.id == vid and v.equipped for v in scenario.vehicles):
            planned = planned_points(scenario, vid)
            plan.plot(planned[:, 0], planned[:, 1], ":", color=line.get_color(), linewidth=1)
        profile.plot(sr.t_s, sr.position[:, 2], color=line.get_color(), label=vid)
    pa, pb = series[own].position[k], series[other].position[k]
    plan.plot([pa[0], pb[0]], [pa[1], pb[1]], "k-", linewidth=1)
    plan.scatter([pa[0], pb[0]], [pa[1], pb[1]], color="k", zorder=3, s=18,
                 label=f"closest approach {d_min:.0f} m at t = {t_min:.1f} s")
    plan.add_patch(matplotlib.patches.Circle(pb[:2], s_m, fill=False, linestyle="--", color="0.5",
                                             label=f"S = {s_m:.0f} m around {other}"))
    centre = (pa[:2] + pb[:2]) / 2
    spans = [np.ptp(sr.position[window[vid], :2], axis=0) for vid, sr in series.items() if window[vid].any()]
    half = max(3 * s_m, 0.55 * float(np.max(spans))) if spans else 3 * s_m
    plan.set_xlim(centre[0] - half, centre[0] + half)
    plan.set_ylim(centre[1] - half, centre[1] + half)
    plan.set_aspect("equal")
    plan.set_xlabel("east (m)")
    plan.set_ylabel("north (m)")
    plan.set_title(f"plan view, t = {t_min - ENCOUNTER_WINDOW_S:.0f} to {t_min + ENCOUNTER_WINDOW_S:.0f} s "
                   f"(dotted: planned route)", fontsize="medium")
    plan.legend(loc="best", fontsize="small")
    profile.axvline(t_min, color="k", linewidth=1, linestyle="--", label="closest approach")
    profile.set_xlabel("t (s)")
    profile.set_ylabel("up (m)")
    profile.set_title("altitude profile", fontsize="medium")
    profile.legend(loc="best", fontsize="small")
    fig.suptitle(f"{scenario.name}: trajectories")
    fig.tight_layout()
    fig.savefig(out / "trajectory.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 4))
    top = 0.0
    for pair, (t, dist, _) in seps.items():
        ax.plot(t, dist, label=f"{pair[0]} - {pair[1]}")
        top = max(top, float(dist[0]))
    ax.axhline(s_m, linestyle="--", color="k", label=f"safety interval S = {s_m:.0f} m")
    ax.scatter([t_min], [d_min], color="k", zorder=3)
    ax.annotate(f"minimum {d_min:.1f} m at t = {t_min:.1f} s", (t_min, d_min), textcoords="offset points",
                xytext=(12, 12), bbox={"boxstyle": "round", "fc": "white", "ec": "0.7"})
    ax.set_ylim(0.0, min(top, max(5 * s_m, 1.5 * d_min)) * 1.05)  # S readable: the far field runs off the top
    ax.set_xlabel("t (s)")
    ax.set_ylabel("separation (m)")
    ax.set_title("separation (the axis ends at 5 S)")
    _legend_outside(ax)
    fig.tight_layout()
    fig.savefig(out / "separation.png", dpi=110)
    plt.close(fig)

    lim = scenario.limits
    for name, attr, limit, ylabel in (
        ("roll_command.png", "roll_cmd_rad", lim.roll_max_deg, "roll command (deg)"),
        ("pitch_rate_command.png", "pitch_rate_cmd_radps", lim.pitch_rate_max_dps, "pitch-rate command (deg/s)"),
    ):
        fig, ax = plt.subplots(figsize=(9, 3.5))
        for vid, cmds in command_series(commands).items():
            ax.plot([c.header.stamp_ns * 1e-9 for c in cmds], [math.degrees(getattr(c, attr)) for c in cmds],
                    label=vid)
        for sign in (1, -1):
            ax.axhline(sign * limit, linestyle="--", color="k", label="limit" if sign > 0 else None)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(ylabel)
        _legend_outside(ax)
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)


def format_summary(summary: dict, title: str) -> str:
    """The human summary of a run (``aca demo``, ``aca up``, ``aca simulate``); ``--json`` prints ``summary``."""
    s = summary
    lines = [title,
             f"  minimum separation {s['min_separation_m']:.1f} m (safety interval {s['separation_minimum_m']:.0f} m)"
             f" at t = {s['min_separation_t_s']:.1f} s; loss of separation: "
             f"{'YES' if s['loss_of_separation'] else 'no'}",
             f"  largest roll command {s['max_abs_roll_cmd_deg']:.1f} deg (limit {s['roll_limit_deg']:.0f}), "
             f"pitch rate {s['max_abs_pitch_rate_cmd_dps']:.2f} deg/s (limit {s['pitch_rate_limit_dps']:.0f})"]
    for vid, v in s["vehicles"].items():
        lines.append(f"  {vid}: time avoiding {v['time_in_mode_s'].get('avoid', 0.0):.1f} s, largest route deviation "
                     f"{v['max_route_deviation_m']:.0f} m, rejoined route: {'yes' if v['rejoined_route'] else 'NO'}")
        lines.append(f"  {vid} flew ({v['dynamics']}): largest bank {v['max_abs_roll_deg']:.1f} deg, flight-path rate "
                     f"{v['max_abs_flight_path_rate_dps']:.2f} deg/s; error RMS bank {v['roll_error_rms_deg']:.2f} deg, "
                     f"pitch rate {v['pitch_rate_error_rms_dps']:.3f} deg/s")
    return "\n".join(lines)


def run_ok(summary: dict) -> bool:
    """No loss of separation, every command within its limits, every equipped vehicle back on its route."""
    return (not summary["loss_of_separation"] and summary["commands_within_limits"]
            and all(v["rejoined_route"] for v in summary["vehicles"].values()))


def write_report(out: Path, scenario: Scenario, truths: list[VehicleState], commands: list[AvoidanceCommand],
                 assessments: list[ConflictAssessment] | None = None) -> dict:
    """Write summary.json, trajectory.csv and the four figures into ``out``, and with the ``assessments`` the
    alert timeline (:mod:`services.alert_timeline`); return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(scenario, truths, commands)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    write_trajectory_csv(out / "trajectory.csv", truths, commands)
    write_figures(out, scenario, truths, commands)
    if assessments is not None and any(v.equipped for v in scenario.vehicles):
        from uav_aca.services.alert_timeline import write_alert_timeline

        write_alert_timeline(out, scenario, truths, assessments)
    return summary
