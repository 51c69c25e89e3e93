"""WGS84 geodetic coordinates and the scenario's local ENU frame, converted through pymap3d.

A scenario may place its ENU frame on the Earth with an ``origin``; its
positions may then be given as latitude, longitude and altitude. Altitudes
are heights above the WGS84 ellipsoid (what pymap3d's ``geodetic2enu``
takes, and what ``foxglove.LocationFix`` and GNSS receivers report), not
above mean sea level: MSL differs from it by the geoid undulation, -107 m
to +85 m on the Earth, which a scenario converts itself if it starts from
MSL.

The conversion is exact ellipsoidal geometry (geodetic -> ECEF -> ENU and
back), not a flat-Earth approximation: a route 100 km long keeps its shape.
The functions are vectorised: scalars or arrays of any one shape in,
float64 arrays of that shape out.
"""

from typing import Annotated

import numpy as np
import pymap3d
from msgspec import Meta, Struct

from uav_aca.schemas.validate import BOUNDS

__all__ = ["Geodetic", "enu_from_geodetic", "enu_vector_from_local", "geodetic_from_enu", "local_vector_from_enu"]


class Geodetic(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A point on or above the Earth: WGS84 latitude and longitude, height above the WGS84 ellipsoid."""

    lat_deg: Annotated[float, Meta(ge=-90.0, le=90.0, description="WGS84 latitude, deg, north positive.")]
    lon_deg: Annotated[float, Meta(ge=-180.0, le=180.0, description="WGS84 longitude, deg, east positive.")]
    alt_m: Annotated[float, Meta(ge=-BOUNDS["m"], le=BOUNDS["m"], description=(
        "Height above the WGS84 ellipsoid (not MSL), m."))]


def enu_from_geodetic(lat_deg, lon_deg, alt_m, origin: Geodetic) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """East, north and up metres of the points from ``origin``."""
    e, n, u = pymap3d.geodetic2enu(*_arrays(lat_deg, lon_deg, alt_m), origin.lat_deg, origin.lon_deg, origin.alt_m)
    return np.asarray(e, dtype=np.float64), np.asarray(n, dtype=np.float64), np.asarray(u, dtype=np.float64)


def geodetic_from_enu(e_m, n_m, u_m, origin: Geodetic) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Latitude (deg), longitude (deg, in [-180, 180]) and ellipsoidal height (m) of ENU points from ``origin``."""
    lat, lon, alt = pymap3d.enu2geodetic(*_arrays(e_m, n_m, u_m), origin.lat_deg, origin.lon_deg, origin.alt_m)
    return np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64), np.asarray(alt, dtype=np.float64)


def enu_vector_from_local(e, n, u, lat_deg, lon_deg, origin: Geodetic) -> tuple[float, float, float]:
    """A vector (a velocity) given in the ENU axes at ``lat_deg, lon_deg``, in the axes of ``origin``'s frame.

    Through ECEF: the two tangent planes differ by the angle between their verticals (1 mrad per 6.4 km).
    """
    x, y, z = pymap3d.enu2uvw(e, n, u, lat_deg, lon_deg)
    return tuple(float(c) for c in pymap3d.uvw2enu(x, y, z, origin.lat_deg, origin.lon_deg))


def local_vector_from_enu(e, n, u, lat_deg, lon_deg, origin: Geodetic) -> tuple[float, float, float]:
    """The inverse of :func:`enu_vector_from_local`: a vector in ``origin``'s ENU axes, in those at the point."""
    x, y, z = pymap3d.enu2uvw(e, n, u, origin.lat_deg, origin.lon_deg)
    return tuple(float(c) for c in pymap3d.uvw2enu(x, y, z, lat_deg, lon_deg))


def _arrays(a, b, c) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three coordinates as float64 arrays of one shape (pymap3d broadcasts; Python lists it would not)."""
    return tuple(np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (a, b, c))))
