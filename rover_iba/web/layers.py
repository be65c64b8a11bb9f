"""What the map draws under the rovers: a world file's obstacles, and map tiles from a URL the
operator gives. Both optional; the local-metres view needs neither (and no internet).

A world (``--world W.toml``, :func:`rover_iba.world.load_world`) is sent to the page in local
NED metres with its home, so the page can also place it on latitude/longitude the way ArduPilot
and the SITL do (rover_iba/mavlink/geodesy.py). A tile template (``--tiles``) is an http(s) URL
with ``{z}``, ``{x}`` and ``{y}`` (the OpenStreetMap "slippy map" scheme: Web Mercator, 256-pixel
tiles, x east and y south from the top-left corner, https://wiki.openstreetmap.org/wiki/Slippy_map_tilenames);
the page's Content-Security-Policy allows images from that origin and no other.
"""

from __future__ import annotations

import re
import urllib.parse
from dataclasses import dataclass
from typing import Any

from rover_iba.errors import ConfigError
from rover_iba.world import CircleObstacle, PolygonObstacle, World

_TEMPLATE_CHARS = re.compile(r"^[A-Za-z0-9\-._~:/?#\[\]@!$&()*+,;=%{}]+$")
_PLACEHOLDER = re.compile(r"\{[^}]*\}")


def world_layer(world: World) -> dict[str, Any]:
    """The world as the page draws it: local NED (north, east) metres and the home it sits at."""
    return {
        "name": world.name,
        "home": {"lat_deg": world.home.lat_deg, "lon_deg": world.home.lon_deg},
        "boundary": None if world.boundary is None else [list(p) for p in world.boundary],
        "polygons": [[list(p) for p in o.points] for o in world.obstacles if isinstance(o, PolygonObstacle)],
        "circles": [[o.center_x_m, o.center_y_m, o.radius_m] for o in world.obstacles
                    if isinstance(o, CircleObstacle)],
        "start": [world.start.x_m, world.start.y_m],
        "goal": [world.goal.x_m, world.goal.y_m],
    }


@dataclass(frozen=True)
class Tiles:
    url: str
    origin: str          # scheme://host[:port], for the Content-Security-Policy
    attribution: str
    max_zoom: int

    def layer(self) -> dict[str, Any]:
        return {"url": self.url, "attribution": self.attribution, "max_zoom": self.max_zoom}


def tiles_from(template: str, attribution: str = "", max_zoom: int = 19, source: str = "web --tiles") -> Tiles:
    """A checked tile template: http(s), a host, ``{z}``/``{x}``/``{y}`` and no other placeholder,
    and nothing that could break out of a URL or a header."""
    parts = urllib.parse.urlsplit(template)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ConfigError(source, "url", f"expected an http(s) URL template, got {template!r}")
    if not _TEMPLATE_CHARS.match(template) or parts.username or parts.password:
        raise ConfigError(source, "url", "expected a plain URL (no spaces, quotes or credentials)")
    found = sorted(_PLACEHOLDER.findall(template))
    if found != ["{x}", "{y}", "{z}"]:
        raise ConfigError(source, "url", f"expected {{z}}, {{x}} and {{y}} once each, found {found or 'none'}")
    if not 0 <= max_zoom <= 24:
        raise ConfigError(source, "--tiles-max-zoom", f"expected 0..24, got {max_zoom}")
    origin = f"{parts.scheme}://{parts.netloc}"
    return Tiles(template, origin, attribution.strip()[:200], max_zoom)
