"""The one small error tree of rover-iba.

    RoverIbaError
    ├── ConfigError          a config or world file is missing, malformed or out of range
    │   └── WorldError       a world file in particular (kept separate so tools can tell)
    ├── LinkError            the MAVLink link failed or was lost
    ├── CommandRejectedError the vehicle refused a command (carries the MAV_RESULT)
    └── PlanningError        a planner was used wrongly (e.g. step before reset)

Every message names what was wrong and, for files, the file and the key.
"""

from __future__ import annotations


class RoverIbaError(Exception):
    """Base of every error rover-iba raises on purpose."""


class ConfigError(RoverIbaError):
    """A configuration file or value is invalid."""

    def __init__(self, source: str, key: str, expected: str) -> None:
        self.source = source
        self.key = key
        self.expected = expected
        super().__init__(f"{source}: {key}: {expected}")


class WorldError(ConfigError):
    """A world file is invalid."""


class LinkError(RoverIbaError):
    """The MAVLink link is unusable."""


class CommandRejectedError(RoverIbaError):
    """The vehicle answered a command with something other than MAV_RESULT_ACCEPTED."""

    def __init__(self, command: int, result: int, text: str = "") -> None:
        self.command = command
        self.result = result
        super().__init__(f"command {command} rejected with MAV_RESULT {result}{': ' + text if text else ''}")


class PlanningError(RoverIbaError):
    """A planner was called in a way its contract forbids."""
