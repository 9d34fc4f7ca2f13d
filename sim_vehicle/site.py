"""Where the landing site is on the planet: the geodetic frame that ground stations draw.

The simulated planet is flat (constant gravity along z, Sec. 2.1), so the map wraps the
descent plane onto the sphere along the site's meridian: downrange x is arc length to the
north, z is height above the site, and east is 0. With radius R,

    latitude  = latitude0 + (x / R) [rad],   longitude = longitude0,   altitude = altitude0 + z.

This is exact and invertible on the sphere of radius R, and it agrees with LOCAL_POSITION_NED
(north = x, east = 0, down = -z) to the sphere's curvature, x^2 / 2R: 0.6 m at 2 km on Mars.

The default site is Jezero crater, where Mars 2020 touched down after its powered descent:
18.4447 N, 77.4508 E (NASA/JPL landing coordinates), at -2569 m relative to the MOLA areoid.
R is Mars's mean volumetric radius, 3389.5 km (NASA Mars fact sheet). A ground station draws
these latitudes and longitudes on its own (Earth) map, where one degree is 1.88 times as long
as on Mars: the track is drawn 1.88 times its length, but every number it reports (latitude,
longitude, altitude, the local position) is the vehicle's own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MARS_MEAN_RADIUS_M = 3_389_500.0


@dataclass(frozen=True)
class LandingSite:
    """The landing site's latitude and longitude [deg], its altitude above the planet's datum
    [m], and the planet's radius [m]."""

    latitude_deg: float = 18.4447
    longitude_deg: float = 77.4508
    altitude_m: float = -2569.0
    planet_radius_m: float = MARS_MEAN_RADIUS_M


@dataclass(frozen=True)
class Geodetic:
    latitude_deg: float
    longitude_deg: float
    altitude_m: float


def geodetic_of(site: LandingSite, x_m: float, z_m: float) -> Geodetic:
    """The geodetic position of the local point (x downrange = north, z up): see the module."""
    return Geodetic(
        site.latitude_deg + math.degrees(x_m / site.planet_radius_m),
        site.longitude_deg,
        site.altitude_m + z_m,
    )
