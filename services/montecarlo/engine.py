"""The Monte Carlo engine: one encounter's closed loop as one compiled function, flown equipped and unequipped.

Each tick does what the services do over the bus, in their order, through
the same kernels they wrap, with the same parameter blocks built by the
same config classes, so a dumped encounter re-flown by `aca simulate`
gives the same minimum separation, bit for bit:

1. separation of the own UAV from every intruder at the tick's truths (the
   report's definition: the 3D distance; LoS inside the protected sphere or
   cylinder; NMAC within ``nmac_horizontal_m`` and ``nmac_vertical_m``;
   loss of DAA well clear, LoDWC, where ``WCV_TAUMOD`` with the campaign's
   thresholds is violated at the tick's truths, positions and velocities,
   :func:`kernels.wellclear.violation_row`; the first such tick's time is
   kept, for alert lead times);
2. perception (``services.kernels.sensors``: the perfect sensor, or the
   radar's or ADS-B's Philox draws at (seed, own id, tick) and their apply
   kernel), the detections in the published order, minus those the
   estimation step would reject;
3. estimation (``services.kernels.tracker``: predict by the stamp
   difference, the scan or the pruning of a tick without one), then the
   published rows (confirmed and coasting);
4. conflict (``decision.assess_tracks``: the reserves inflated by the
   tracks' sigma; ``alerting.grade_tracks``: each published track's DO-365
   alert level with the scenario's alerter, its history kept by track key
   for the hysteresis time as the step keeps it by id, so the first tick at
   or above each level is the one `aca simulate`'s assessments show) and
   avoidance (``decision.avoid_tick``: route, resolution, mode machine,
   guidance; its state arrays carry the side of passage and
   the last safe velocity), the threat remembered by track key as the step
   remembers it by id;
5. the sim: the own UAV through the point-mass model on the command,
   intruders through their manoeuvres; the unequipped twin flies straight.

Each flight has its own intruders' truths: a pursuer chases the UAV of its
flight (the equipped UAV's truth of the tick, or the straight twin's), so
in a pursuit the twin's intruders fly another path; every other intruder
flies the same, bit for bit, in both. Route cost: the distance from the
planned path (start, route, then straight on) averaged and maximised over the ticks, and the extra
path length: the length flown less the progress along the planned path
(the arc length of its point nearest the final position), the detour
whatever the speed.

A Python loop hands the encounters of a batch one by one to the compiled
flight (one call is ~10 ms of compiled work and ~20 us of dispatch): the
encounters are independent, so a result does not depend on its batch.
"""

from __future__ import annotations

import math

import numpy as np
from uav_aca.services.kernels.jit import njit

from uav_aca.schemas import ALERT_LEVEL_NAMES, Adsb, Cylinder, Radar, Scenario
from uav_aca.services.avoidance.step import AvoidanceConfig
from uav_aca.services.conflict.step import ConflictConfig
from uav_aca.services.estimation.step import EstimationConfig, estimation_params
from uav_aca.services.kernels import alerting, decision, tracker
from uav_aca.services.kernels.angles import velocity_from_row
from uav_aca.services.kernels.alerting import initial_history
from uav_aca.services.kernels.dynamics import point_mass_row
from uav_aca.services.kernels.manoeuvre import intruder_row
from uav_aca.services.kernels.sensors import (
    _adsb_draws, _radar_draws, adsb_apply, radar_apply, radar_doppler_draws, radar_range_rates, scan_due_row,
)
from uav_aca.services.kernels.wellclear import PRESETS, WellClear, violation_row
from uav_aca.services.perception.step import PerceptionConfig
from uav_aca.services.sim.step import SimConfig
from uav_aca.services.sim.step import init as sim_init

RESULT = np.dtype([
    ("id", np.int64), ("class_index", np.int64), ("intruders", np.int64),
    ("min_separation_unequipped_m", np.float64), ("min_separation_equipped_m", np.float64),
    ("los_unequipped", np.bool_), ("los_equipped", np.bool_),
    ("nmac_unequipped", np.bool_), ("nmac_equipped", np.bool_),
    ("mean_deviation_m", np.float64), ("max_deviation_m", np.float64), ("extra_path_m", np.float64),
    ("alerted", np.bool_), ("emergency", np.bool_), ("track_overflow", np.bool_),
    ("lodwc_unequipped", np.bool_), ("lodwc_equipped", np.bool_),
    ("t_lodwc_unequipped_s", np.float64), ("t_lodwc_equipped_s", np.float64),
    ("t_alert_preventive_s", np.float64), ("t_alert_corrective_s", np.float64), ("t_alert_warning_s", np.float64),
    ("weight", np.float64),
])
"""One encounter's results (``t_lodwc_*_s``: the first tick's time not well clear, NaN if never;
``t_alert_*_s``: the first tick's time a track of the equipped flight was graded at or above that level,
NaN if never; ``weight``: the encounter's importance weight, 1 unless the campaign sets it)."""

ALERT_FIELDS = tuple(f"t_alert_{name}_s" for name in ALERT_LEVEL_NAMES[1:])
"""The first-alert fields, preventive first (level 1 .. 3)."""

PERFECT, RADAR, ADSB = 0, 1, 2
TRACK_ROOM = 64
"""Track table rows beyond the intruders: tentative tracks of false alarms live a few scans."""

# The compiled flight's output slots.
(_MIN_U, _MIN_E, _LOS_U, _LOS_E, _NMAC_U, _NMAC_E, _MEAN_DEV, _MAX_DEV, _EXTRA, _ALERTED, _EMERGENCY,
 _OVERFLOW, _T_LODWC_U, _T_LODWC_E, _T_ALERT) = range(15)
_OUTPUTS = _T_ALERT + alerting.LEVELS


def empty(n: int) -> np.ndarray:
    results = np.zeros(n, dtype=RESULT)
    results["weight"] = 1.0
    return results


@njit(cache=True)
def _separation(p_o, p_i, k, separation, half_height, cylinder, nmac_h, nmac_v, out, slot_min, slot_los,
                slot_nmac):
    """Fold the tick's separations of the own position ``p_o`` from the first ``k`` intruders into ``out``."""
    for j in range(k):
        dx, dy, dz = p_i[j, 0] - p_o[0], p_i[j, 1] - p_o[1], p_i[j, 2] - p_o[2]
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        horizontal = math.sqrt(dx * dx + dy * dy)
        if dist < out[slot_min]:
            out[slot_min] = dist
        if (horizontal < separation and abs(dz) < half_height) if cylinder else dist < separation:
            out[slot_los] = 1.0
        if horizontal < nmac_h and abs(dz) < nmac_v:
            out[slot_nmac] = 1.0


@njit(cache=True)
def _well_clear(t, p_o, v_o, p_i, v_i, k, wc, out, slot):
    """The first time ``t`` the own state ``p_o, v_o`` is not well clear of one of the first ``k``
    intruders (``WCV_TAUMOD`` with the thresholds ``wc``, at this instant) into ``out[slot]`` (NaN: not yet)."""
    if out[slot] == out[slot]:
        return
    for j in range(k):
        if violation_row(p_i[j, 0] - p_o[0], p_i[j, 1] - p_o[1], p_i[j, 2] - p_o[2], v_o[0] - v_i[j, 0],
                         v_o[1] - v_i[j, 1], v_o[2] - v_i[j, 2], wc[0], wc[1], wc[2], wc[3]):
            out[slot] = t
            return


@njit(cache=True)
def _grade(now_s, p_o, v_o, p_tr, v_tr, keys, k, prm, fresh, store_key, store, stored, history, raw, level,
           t_lowc, out):
    """The conflict step's grading of the ``k`` published tracks (track keys ``keys``), and the first time
    at or above each level into ``out[_T_ALERT:]``; returns the history store ``(store_key, store, stored)``.

    The store is the step's ``ConflictState.history`` with the track key for the id: a track's row is
    looked up before grading (``fresh`` if absent), then the rows of absent tracks graded within the
    hysteresis time are kept and the tick's rows written, in that order, as the step does (a row older
    than the window, still stored, is what a returning track resumes: its last level selects the early
    alerting time).
    """
    width = store.shape[1]
    for r in range(k):
        history[r] = fresh
        for s in range(stored):
            if store_key[s] == keys[r]:
                history[r] = store[s]
                break
    alerting.grade_tracks(p_o, v_o, p_tr, v_tr, k, prm, history, now_s, raw, level, t_lowc)
    window = prm[alerting.P_HYSTERESIS]
    kept = 0
    for s in range(stored):
        if now_s - store[s, alerting.H_LAST_TIME] <= window:
            current = False
            for r in range(k):
                if keys[r] == store_key[s]:
                    current = True
                    break
            if not current:
                store_key[kept] = store_key[s]
                store[kept] = store[s]
                kept += 1
    if kept + k > store.shape[0]:
        grown_key, grown = np.empty(2 * (kept + k), np.int64), np.empty((2 * (kept + k), width))
        grown_key[:kept], grown[:kept] = store_key[:kept], store[:kept]
        store_key, store = grown_key, grown
    for r in range(k):
        store_key[kept + r] = keys[r]
        store[kept + r] = history[r]
    for lv in range(1, alerting.LEVELS + 1):
        slot = _T_ALERT + lv - 1
        if out[slot] != out[slot]:
            for r in range(k):
                if level[r] >= lv:
                    out[slot] = now_s
                    break
    return store_key, store, kept + k


@njit(cache=True)
def _nearest(p, path):
    """``(distance, arc length)`` of the point of the polyline ``path`` nearest ``p`` (the report's deviation)."""
    best, along, start = math.inf, 0.0, 0.0
    for s in range(path.shape[0] - 1):
        ax, ay, az = path[s, 0], path[s, 1], path[s, 2]
        bx, by, bz = path[s + 1, 0] - ax, path[s + 1, 1] - ay, path[s + 1, 2] - az
        length2 = bx * bx + by * by + bz * bz
        if length2 == 0.0:
            continue
        t = ((p[0] - ax) * bx + (p[1] - ay) * by + (p[2] - az) * bz) / length2
        t = min(max(t, 0.0), 1.0)
        dx, dy, dz = p[0] - (ax + t * bx), p[1] - (ay + t * by), p[2] - (az + t * bz)
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if d < best:
            best, along = d, start + t * math.sqrt(length2)
        start += math.sqrt(length2)
    return best, along


@njit(cache=True)
def _fly(own_p0, own_v0, own_state0, model, int_p0, int_v0, table, offsets, ticks, dt_ns,
         sensor, sensor_prm, rate_std, period_ns, address, meas_r, tracker_prm, assess_prm, avoid_prm, waypoints,
         n_wp, path, separation, half_height, cylinder, nmac_h, nmac_v, wc, alert_prm, fresh_history, out):
    """One encounter, equipped and unequipped, from tick 0 to ``ticks``; results into ``out`` (``_OUTPUTS``).

    ``rate_std`` the radar's range-rate sigma (NaN: no range rate; ``meas_r[3]`` its floored variance)."""
    k_int = int_p0.shape[0]
    dt = dt_ns * 1e-9
    key0, key1, vehicle = address[0], address[1], address[2]

    p_o, v_o = own_p0.copy(), own_v0.copy()
    speed, heading, gamma, roll = own_state0[0], own_state0[1], own_state0[2], own_state0[3]
    p_u = own_p0.copy()
    p_i, v_i = int_p0.copy(), int_v0.copy()
    p_iu, v_iu = int_p0.copy(), int_v0.copy()
    no_manoeuvre = np.empty((0, table.shape[1]))

    m = k_int + TRACK_ROOM
    X, P = np.zeros((m, 6)), np.zeros((m, 6, 6))
    key, status = np.zeros(m, np.int64), np.zeros(m, np.int64)
    history, age, hits, misses = np.zeros(m, np.int64), np.zeros(m, np.int64), np.zeros(m, np.int64), \
        np.zeros(m, np.int64)
    identified = np.zeros(m, np.bool_)
    n, next_id = 0, 1
    Z, R = np.zeros((m, 6)), np.zeros((m, 6))
    dim, polar, target = np.zeros(m, np.int64), np.zeros(m, np.bool_), np.zeros(m, np.int64)
    det_t = np.zeros(m, np.int64)
    det_p, det_v = np.zeros((m, 3)), np.zeros((m, 3))
    # Per-tick buffers, allocated once: the radar's scan (grown if false alarms ever outnumber the room)
    # and the published tracks (the kernels read their first k rows).
    room = k_int + 8
    r_m, az_m, el_m, who = np.empty(room), np.empty(room), np.empty(room), np.empty(room, np.int64)
    rr_m = np.empty(room)
    doppler = rate_std == rate_std
    observer = np.empty(6)
    p_tr, v_tr, sigma, reserve = np.empty((m, 3)), np.empty((m, 3)), np.empty(m), np.empty(m)
    los_sigma, direction_sigma = np.empty(m), np.empty(m)
    assessed = np.empty((m, len(decision.ASSESS_COLUMNS)))
    pub_key = np.empty(m, np.int64)
    graded = np.empty((m, fresh_history.shape[0]))
    raw, level, t_lowc = np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m)
    store_key, store, stored = np.empty(m, np.int64), np.empty((m, fresh_history.shape[0])), 0

    state_f, state_i = decision.initial_state()
    command = np.empty(decision.OUT)
    has_threat, threat_key = False, 0

    out[:] = 0.0
    out[_MIN_U] = out[_MIN_E] = math.inf
    out[_T_LODWC_U] = out[_T_LODWC_E] = math.nan
    out[_T_ALERT:] = math.nan
    dev_sum, length_e, progress = 0.0, 0.0, 0.0
    overflow = False

    for tick in range(ticks + 1):
        stamp = tick * dt_ns
        _separation(p_o, p_i, k_int, separation, half_height, cylinder, nmac_h, nmac_v, out, _MIN_E, _LOS_E,
                    _NMAC_E)
        _separation(p_u, p_iu, k_int, separation, half_height, cylinder, nmac_h, nmac_v, out, _MIN_U, _LOS_U,
                    _NMAC_U)
        _well_clear(stamp * 1e-9, p_o, v_o, p_i, v_i, k_int, wc, out, _T_LODWC_E)
        _well_clear(stamp * 1e-9, p_u, own_v0, p_iu, v_iu, k_int, wc, out, _T_LODWC_U)
        dev, progress = _nearest(p_o, path)
        dev_sum += dev
        out[_MAX_DEV] = max(out[_MAX_DEV], dev)

        # Perception: the scan's valid detections, in the published order.
        scan = sensor == PERFECT or scan_due_row(stamp, dt_ns, period_ns)
        d = 0
        if sensor == PERFECT:
            for j in range(k_int):
                Z[d, 0:3], Z[d, 3:6] = p_i[j], v_i[j]
                R[d, :] = meas_r
                dim[d], polar[d], target[d] = 6, False, -2 - j
                d += 1
        elif scan and sensor == RADAR:
            u, noise, fa = _radar_draws(key0, key1, tick, vehicle, k_int, sensor_prm)
            size = k_int + fa.shape[0]
            if size > room:
                room = size
                r_m, az_m, el_m, who = np.empty(room), np.empty(room), np.empty(room), np.empty(room, np.int64)
                rr_m = np.empty(room)
            count = radar_apply(p_o, heading, p_i, u, noise, fa, sensor_prm, r_m, az_m, el_m, who)
            if doppler:
                rate_noise, false_rates = radar_doppler_draws(key0, key1, tick, vehicle, k_int, fa.shape[0])
                radar_range_rates(p_o, v_o, p_i, v_i, who, count, rate_noise, false_rates, rate_std, rr_m)
            for c in range(count):
                if d == m:
                    break
                if (r_m[c] > 0.0 and math.isfinite(r_m[c]) and math.isfinite(az_m[c]) and math.isfinite(el_m[c])
                        and (not doppler or math.isfinite(rr_m[c]))):
                    Z[d, 0], Z[d, 1], Z[d, 2] = r_m[c], az_m[c], el_m[c]
                    R[d, 0:4] = meas_r[0:4]
                    dim[d], polar[d], target[d] = 3, True, tracker.NO_TARGET
                    if doppler:
                        Z[d, 3], dim[d] = rr_m[c], 4
                    d += 1
        elif scan and sensor == ADSB:
            zp, zv = _adsb_draws(key0, key1, tick, vehicle, k_int)
            count = adsb_apply(p_o, p_i, v_i, zp, zv, sensor_prm, det_t, det_p, det_v)
            for c in range(count):
                Z[d, 0:3], Z[d, 3:6] = det_p[c], det_v[c]
                R[d, :] = meas_r
                dim[d], polar[d], target[d] = 6, False, -2 - det_t[c]
                d += 1

        # Estimation.
        if not overflow:
            if n and tick > 0:
                tracker.tracker_predict(X, P, n, dt, tracker_prm[0, tracker.ACCEL_PSD])
            if scan and n + d:
                if n + d > m:
                    overflow = True
                else:
                    observer[0:3], observer[3:6] = p_o, v_o
                    n, next_id, _ = tracker.tracker_scan(
                        X, P, key, identified, status, history, age, hits, misses, n, next_id, Z[:d], R[:d],
                        dim[:d], polar[:d], target[:d], observer, tracker_prm)
            elif n:
                n = tracker.tracker_prune(X, P, key, identified, status, history, age, hits, misses, n,
                                          tracker_prm)
        rows = tracker.tracker_published(status, n if not overflow else 0)
        k = rows.shape[0]
        hint_row = -1
        for r in range(k):
            j = rows[r]
            p_tr[r], v_tr[r] = X[j, 0:3], X[j, 3:6]
            pub_key[r] = key[j]
            sigma[r] = math.sqrt(max(P[j, 0, 0] + P[j, 1, 1] + P[j, 2, 2], 0.0))
            los_sigma[r] = decision.line_of_sight_sigma(p_o, X[j], P[j])
            direction_sigma[r] = decision.turn_sigma(X[j], P[j])
            if has_threat and hint_row < 0 and key[j] == threat_key:
                hint_row = r

        # Conflict and avoidance.
        decision.assess_tracks(p_o, v_o, p_tr, v_tr, sigma, k, assess_prm, assessed)
        store_key, store, stored = _grade(stamp * 1e-9, p_o, v_o, p_tr, v_tr, pub_key, k, alert_prm, fresh_history,
                                          store_key, store, stored, graded, raw, level, t_lowc, out)
        for r in range(k):
            reserve[r] = assessed[r, decision.A_RESERVE]
        decision.avoid_tick(stamp, stamp, stamp, stamp, p_o, v_o, p_tr, v_tr, reserve, k, hint_row, waypoints, n_wp,
                            avoid_prm, state_f, state_i, command, None, None, los_sigma, direction_sigma)
        chosen = int(command[decision.O_CHOSEN])
        if chosen >= 0:
            has_threat, threat_key = True, key[rows[chosen]]
        mode = int(command[decision.O_MODE])
        if mode != decision.NOMINAL:
            out[_ALERTED] = 1.0
        if mode == decision.EMERGENCY:
            out[_EMERGENCY] = 1.0
        if tick == ticks:
            break

        # The sim.
        x0, y0, z0, ve0, vn0, vu0 = p_o[0], p_o[1], p_o[2], v_o[0], v_o[1], v_o[2]
        p_o[0], p_o[1], p_o[2], speed, heading, gamma, roll = point_mass_row(
            p_o[0], p_o[1], p_o[2], speed, heading, gamma, roll, command[decision.O_ROLL],
            command[decision.O_Q], command[decision.O_SPEED], model[0], model[1], model[2], model[3],
            model[4], model[5], model[6], model[7])
        v_o[0], v_o[1], v_o[2] = velocity_from_row(speed, heading, gamma)
        length_e += math.sqrt((p_o[0] - x0) ** 2 + (p_o[1] - y0) ** 2 + (p_o[2] - z0) ** 2)
        for j in range(k_int):
            p_i[j, 0], p_i[j, 1], p_i[j, 2], v_i[j, 0], v_i[j, 1], v_i[j, 2] = intruder_row(
                p_i[j, 0], p_i[j, 1], p_i[j, 2], v_i[j, 0], v_i[j, 1], v_i[j, 2], tick, dt_ns,
                table[offsets[j]:offsets[j + 1]], x0, y0, z0, ve0, vn0, vu0)
            p_iu[j, 0], p_iu[j, 1], p_iu[j, 2], v_iu[j, 0], v_iu[j, 1], v_iu[j, 2] = intruder_row(
                p_iu[j, 0], p_iu[j, 1], p_iu[j, 2], v_iu[j, 0], v_iu[j, 1], v_iu[j, 2], tick, dt_ns,
                table[offsets[j]:offsets[j + 1]], p_u[0], p_u[1], p_u[2], own_v0[0], own_v0[1], own_v0[2])
        p_u[0], p_u[1], p_u[2], _, _, _ = intruder_row(p_u[0], p_u[1], p_u[2], own_v0[0], own_v0[1], own_v0[2],
                                                       tick, dt_ns, no_manoeuvre, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    out[_MEAN_DEV] = dev_sum / (ticks + 1)
    out[_EXTRA] = length_e - progress
    out[_OVERFLOW] = 1.0 if overflow else 0.0


def _inputs(scenario: Scenario, nmac_horizontal_m: float, nmac_vertical_m: float, well_clear: WellClear) -> tuple:
    """The compiled flight's arguments, built by the services' own config classes."""
    equipped = [v for v in scenario.vehicles if v.equipped]
    if len(equipped) != 1:
        raise ValueError(f"{scenario.name}: the engine flies one equipped vehicle, got {len(equipped)}")
    own = equipped[0]
    row = scenario.vehicles.index(own)
    sim = SimConfig.from_scenario(scenario)
    state, _ = sim_init(scenario, sim)
    table, offsets = sim.intruder_manoeuvres
    free = sim.free_rows
    perception = PerceptionConfig.from_scenario(scenario, own.id)
    estimation = EstimationConfig.from_scenario(scenario, own.id)
    conflict = ConflictConfig.from_scenario(scenario)
    avoidance = AvoidanceConfig.from_scenario(scenario, own.id)
    if avoidance.trigger != "paper":
        # The compiled flight grades alerts, but its avoidance tick starts on the paper's trigger: on an
        # alert trigger it would fly another law than `aca simulate`.
        raise ValueError(f"{scenario.name}: the engine flies the paper's trigger only, got {avoidance.trigger!r}")
    sensors = scenario.sensors
    if isinstance(sensors, Radar):
        kind = RADAR
        sr = max(perception.range_std_m, estimation.range_std_floor_m)
        sa = max(max(perception.azimuth_std_rad, perception.elevation_std_rad), estimation.angle_std_floor_rad)
        rate_std = math.nan if perception.range_rate_std_mps is None else perception.range_rate_std_mps
        sv = 0.0 if rate_std != rate_std else max(rate_std, estimation.range_rate_std_floor_mps)
        meas_r = [sr * sr, sa * sa, sa * sa, sv * sv, 0.0, 0.0]
    else:
        kind, rate_std = ADSB if isinstance(sensors, Adsb) else PERFECT, math.nan
        sp = max(perception.position_std_m, estimation.position_std_floor_m) if kind == ADSB \
            else estimation.position_std_floor_m
        sv = max(perception.velocity_std_mps, estimation.velocity_std_floor_mps) if kind == ADSB \
            else estimation.velocity_std_floor_mps
        meas_r = [sp * sp] * 3 + [sv * sv] * 3
    key0, key1, vehicle = perception.stream_key
    volume = scenario.separation.volume
    cylinder = isinstance(volume, Cylinder)
    path = np.vstack([own.position, avoidance.waypoints])
    return (
        state.position[row].copy(), state.velocity[row].copy(),
        np.array([state.speed[row], state.heading[row], state.gamma[row], state.roll[row]]),
        np.array(sim.model_params), np.ascontiguousarray(state.position[free]),
        np.ascontiguousarray(state.velocity[free]), table, offsets,
        round(scenario.duration_s / scenario.dt_s), sim.dt_ns, kind,
        perception.sensor_params if kind != PERFECT else np.zeros(1), rate_std, max(perception.period_ns, 1),
        np.array([key0, key1, vehicle], dtype=np.int64), np.array(meas_r), estimation_params(estimation),
        conflict.kernel_params, avoidance.kernel_params, avoidance.waypoints, len(avoidance.route), path,
        scenario.separation.minimum_m, volume.half_height_m if cylinder else math.inf, cylinder,
        nmac_horizontal_m, nmac_vertical_m, np.array(well_clear, dtype=np.float64),
        conflict.alert_params, initial_history(conflict.alerting.alerting_n),
    )


def fly(scenarios: list[Scenario], nmac_horizontal_m: float = 152.4, nmac_vertical_m: float = 30.48,
        well_clear: WellClear = PRESETS["do365_noncoop"]) -> np.ndarray:
    """Every scenario's results (``id`` and ``class_index`` left 0 for the caller); loss of DAA well
    clear judged with the thresholds ``well_clear``, whatever the scenarios' own volume; the alerts graded
    with each scenario's own ``[alerting]``, as its conflict service would grade them."""
    results = empty(len(scenarios))
    out = np.empty(_OUTPUTS)
    for e, scenario in enumerate(scenarios):
        _fly(*_inputs(scenario, nmac_horizontal_m, nmac_vertical_m, well_clear), out)
        r = results[e]
        r["intruders"] = len(scenario.vehicles) - 1
        r["min_separation_unequipped_m"], r["min_separation_equipped_m"] = out[_MIN_U], out[_MIN_E]
        r["los_unequipped"], r["los_equipped"] = out[_LOS_U] != 0, out[_LOS_E] != 0
        r["nmac_unequipped"], r["nmac_equipped"] = out[_NMAC_U] != 0, out[_NMAC_E] != 0
        r["mean_deviation_m"], r["max_deviation_m"] = out[_MEAN_DEV], out[_MAX_DEV]
        r["extra_path_m"] = out[_EXTRA]
        r["alerted"], r["emergency"], r["track_overflow"] = out[_ALERTED] != 0, out[_EMERGENCY] != 0, \
            out[_OVERFLOW] != 0
        r["t_lodwc_unequipped_s"], r["t_lodwc_equipped_s"] = out[_T_LODWC_U], out[_T_LODWC_E]
        r["lodwc_unequipped"], r["lodwc_equipped"] = out[_T_LODWC_U] == out[_T_LODWC_U], \
            out[_T_LODWC_E] == out[_T_LODWC_E]
        for i, name in enumerate(ALERT_FIELDS):
            r[name] = out[_T_ALERT + i]
    return results


def warm_up() -> None:
    """Compile the flight (or load it from numba's cache) on one short encounter of every sensor."""
    from uav_aca.schemas import Adsb, Perfect
    from uav_aca.services.montecarlo import generator

    for sensors in (Perfect(), Radar(), Adsb()):
        config = generator.GeneratorConfig(model="classes", sensors=sensors, duration_s=1.0,
                                           time_to_cpa_s=(0.5, 1.0))
        fly([generator.encounter(0, 0, config)[0]])
