"""An equipped vehicle flown by JSBSim (``dynamics = "jsbsim"``): the guidance commands through an inner loop
into a 6-DOF flight model nobody here wrote.

The model is JSBSim's Cessna 172P (``c172p``, shipped in the ``jsbsim`` wheel's ``aircraft/``): a light
aircraft whose speeds are the scenarios' UAV speeds (trimmed level at 1 km: 12.8° angle of attack at 27 m/s,
77 % throttle at 60 m/s), with no flight-control system of its own (``c172x`` carries JSBSim's autopilot), so
:func:`services.kernels.autopilot.inner_loop` is the only controller on its surfaces.

Frames: JSBSim flies on the WGS84 Earth, north-east-down; the scenario is ENU metres from its ``origin``,
or, without one, from :data:`DEFAULT_ORIGIN` (any fixed point would do: only the ENU values leave this
module). Positions go through pymap3d both ways, velocities through ECEF into the origin's axes
(:mod:`schemas.geodetic`); the truth's heading and flight path are those of the ENU velocity, its roll
JSBSim's bank.

Time: JSBSim steps at ``dt / n`` with ``n = ceil(dt * RATE_HZ)`` integer substeps per sim tick (0.05 s:
6 at 120 Hz), the loop at every substep, the tick's command held. No wall clock, no randomness: the same
commands fly the same states, bit for bit.

A :class:`JsbsimVehicle` is mutable (JSBSim's state is C++), so the sim state that holds it is spent once
stepped: :meth:`JsbsimVehicle.fly` refuses a tick other than the next. Replay needs no FDM: it starts from
the recorded truths; re-flying a run is running its scenario again.

A command with a non-finite value never reaches JSBSim: the vehicle keeps its last good setpoint and counts
the command in ``rejected``.
"""

from __future__ import annotations

import math

from uav_aca.schemas import Geodetic, VehicleLimits
from uav_aca.schemas.geodetic import enu_from_geodetic, enu_vector_from_local, geodetic_from_enu, local_vector_from_enu
from uav_aca.services.kernels.angles import heading_flight_path_row
from uav_aca.services.kernels.autopilot import Integrators, Limits, Measured, Setpoint, Surfaces, inner_loop

__all__ = ["AIRCRAFT", "DEFAULT_ORIGIN", "RATE_HZ", "JsbsimVehicle", "substeps"]

AIRCRAFT = "c172p"
RATE_HZ = 120.0
"""JSBSim's usual rate; the substep is the tick divided by the smallest integer that reaches it."""
DEFAULT_ORIGIN = Geodetic(lat_deg=0.0, lon_deg=0.0, alt_m=0.0)
"""Where a scenario without an ``origin`` is put on the Earth for JSBSim."""
FT = 0.3048
AIRSPEED_MIN_MPS = 28.0
"""The c172p's own speed floor, over the scenario's ``speed_min_mps`` when that is lower. Trimmed level at 1 km
and its loaded 1880 lb it needs 12.8° of angle of attack at 27 m/s, 8.6° at 30 and 3.5° at 40 (77 % throttle at
60 m/s); its lift table peaks at 16°, and the loop's stall protection pushes above 13.2°."""

_CONTROLS = ("fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm", "fcs/throttle-cmd-norm")


def substeps(dt_s: float) -> int:
    """Integer JSBSim steps per sim tick: the flight model's step is at most 1/RATE_HZ."""
    return max(1, math.ceil(dt_s * RATE_HZ - 1e-9))


def _jsbsim():
    try:
        import jsbsim
    except ImportError as e:  # an optional extra: say which
        raise RuntimeError("dynamics = \"jsbsim\" needs the jsbsim package: pip install 'uav-aca[jsbsim]'") from e
    jsbsim.FGJSBBase().debug_lvl = 0  # no banner, no trim report on stdout
    return jsbsim


class JsbsimVehicle:
    """One JSBSim aircraft trimmed at a scenario vehicle's initial state, flown tick by tick."""

    def __init__(self, position, velocity, limits: VehicleLimits, dt_s: float, origin: Geodetic | None = None):
        jsbsim = _jsbsim()
        self.origin = origin or DEFAULT_ORIGIN
        self.n = substeps(dt_s)
        self.dt = dt_s / self.n
        self.tick = 0
        self.rejected = 0
        self.limits = Limits(math.radians(limits.roll_max_deg), math.radians(limits.pitch_rate_max_dps),
                             math.radians(limits.flight_path_max_deg), max(limits.speed_min_mps, AIRSPEED_MIN_MPS),
                             limits.speed_max_mps)
        fdm = jsbsim.FGFDMExec(None)
        fdm.load_model(AIRCRAFT)
        fdm.set_dt(self.dt)
        lat, lon, alt = (float(c) for c in geodetic_from_enu(*position, self.origin))
        ve, vn, vu = local_vector_from_enu(*velocity, lat, lon, self.origin)
        heading, gamma = heading_flight_path_row(ve, vn, vu)
        fdm["ic/lat-geod-deg"], fdm["ic/long-gc-deg"] = lat, lon
        fdm["ic/psi-true-deg"] = math.degrees(heading) % 360.0
        fdm["ic/vt-fps"] = math.sqrt(ve * ve + vn * vn + vu * vu) / FT
        fdm["ic/gamma-deg"] = math.degrees(gamma)
        fdm["ic/h-sl-ft"] = alt / FT
        fdm.run_ic()
        # JSBSim's sea level is not quite the ellipsoid away from the equator: one correction puts it there.
        fdm["ic/h-sl-ft"] = (alt / FT) + fdm["ic/h-sl-ft"] - fdm["position/geod-alt-ft"]
        fdm.run_ic()
        fdm["propulsion/set-running"] = -1
        fdm["fcs/mixture-cmd-norm"] = 1.0
        try:
            fdm["simulation/do_simple_trim"] = 1  # steady flight at the initial speed and flight path
        except jsbsim.TrimFailureError as e:
            raise RuntimeError(f"JSBSim cannot trim its {AIRCRAFT} at the vehicle's initial "
                               f"{math.sqrt(ve * ve + vn * vn + vu * vu):.1f} m/s, flight path "
                               f"{math.degrees(gamma):.1f} deg, {alt:.0f} m ({e})") from None
        self.fdm = fdm
        self.trim = Surfaces(*(fdm[name] for name in _CONTROLS))
        self.integrators = Integrators(gamma_ref=self.measured().gamma)
        self.setpoint = Setpoint(0.0, 0.0, self.measured().airspeed)

    def measured(self) -> Measured:
        f = self.fdm
        return Measured(f["attitude/phi-rad"], f["attitude/theta-rad"], f["flight-path/gamma-rad"], f["aero/alpha-rad"],
                        f["velocities/p-rad_sec"], f["velocities/q-rad_sec"], f["velocities/r-rad_sec"],
                        f["aero/beta-rad"], f["accelerations/Nz"], f["velocities/vt-fps"] * FT)

    def state(self) -> tuple[list[float], list[float], float]:
        """ENU position (m), ENU velocity (m/s) and bank (rad) now."""
        f = self.fdm
        lat, lon = f["position/lat-geod-deg"], f["position/long-gc-deg"]
        e, n, u = enu_from_geodetic(lat, lon, f["position/geod-alt-ft"] * FT, self.origin)
        velocity = enu_vector_from_local(f["velocities/v-east-fps"] * FT, f["velocities/v-north-fps"] * FT,
                                         -f["velocities/v-down-fps"] * FT, lat, lon, self.origin)
        return [float(e), float(n), float(u)], list(velocity), f["attitude/phi-rad"]

    def fly(self, tick: int, command: tuple[float, float, float] | None):
        """Fly from ``tick`` to the next under ``(roll rad, pitch rate rad/s, speed m/s)``; ``None`` holds
        wings level, the flight path and the speed. Returns :meth:`state` after it."""
        if tick != self.tick:
            raise RuntimeError(f"JSBSim vehicle at tick {self.tick} asked to fly tick {tick}: a sim state "
                               "holding a flight model is stepped once")
        if command is None:
            self.setpoint = Setpoint(0.0, 0.0, self.setpoint.speed)
        elif all(math.isfinite(c) for c in command):
            self.setpoint = Setpoint(*command)
        else:
            self.rejected += 1
        for _ in range(self.n):
            controls, self.integrators = inner_loop(self.measured(), self.setpoint, self.integrators, self.trim,
                                                    self.limits, self.dt)
            for name, value in zip(_CONTROLS, controls):
                self.fdm[name] = value
            self.fdm.run()
        self.tick += 1
        return self.state()
