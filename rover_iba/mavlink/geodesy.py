"""Local NED metres <-> latitude/longitude, the way ArduPilot's ``Location`` class does it.

ArduPilot converts with a flat-earth approximation around a reference point: 1e-7 degree of
latitude is ``LATLON_TO_M`` metres and longitude is scaled by cos(latitude)
(``libraries/AP_Common/Location.cpp``). Using the same formula keeps the SITL's and a real
rover's numbers consistent at the centimetre level over a few hundred metres.
"""

from __future__ import annotations

import math

LATLON_TO_M = 0.011131884502145034  # metres per 1e-7 degree (ArduPilot Location.h)


def _lon_scale(lat_deg: float) -> float:
    return max(math.cos(math.radians(lat_deg)), 0.01)


def latlon_from_ned(origin_lat_deg: float, origin_lon_deg: float, north_m: float,
                    east_m: float) -> tuple[float, float]:
    lat_e7 = origin_lat_deg * 1e7 + north_m / LATLON_TO_M
    lat = lat_e7 * 1e-7
    lon = origin_lon_deg + (east_m / LATLON_TO_M) / _lon_scale(0.5 * (origin_lat_deg + lat)) * 1e-7
    return lat, lon


def ned_from_latlon(origin_lat_deg: float, origin_lon_deg: float, lat_deg: float,
                    lon_deg: float) -> tuple[float, float]:
    north = (lat_deg - origin_lat_deg) * 1e7 * LATLON_TO_M
    east = (lon_deg - origin_lon_deg) * 1e7 * LATLON_TO_M * _lon_scale(0.5 * (origin_lat_deg + lat_deg))
    return north, east
