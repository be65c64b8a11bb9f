"""The bundled SITL against a recording of a genuine ArduRover 4.7 SITL.

``tests/fixtures/ardupilot-rover-4.7.json`` is what ``sitl/rigs/fidelity_script.py`` recorded on
ArduPilot's own SITL (``python -m sitl.rigs.record_ardupilot``). Here the same script drives
the bundled SITL in this process, stepped by the script (``sitl/rigs/lockstep.py``, so no figure
depends on how busy the host is), and every finding is compared with the recording within the
tolerances stated in ``tests/fidelity_compare.py``. ``tests/test_sitl_fidelity_e2e.py``
re-records the genuine SITL, when there is one, and holds it to the same recording.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from sitl.rigs.record_ardupilot import record_bundled
from tests.fidelity_compare import checks, compare

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "ardupilot-rover-4.7.json"


@pytest.fixture(scope="module")
def recorded() -> dict[str, Any]:
    return dict(json.loads(FIXTURE.read_text(encoding="utf-8")))


@pytest.fixture(scope="module")
def bundled() -> dict[str, Any]:
    return record_bundled()


def test_the_recording_is_of_ardurover_4_7_with_a_steady_feed(recorded: dict[str, Any]) -> None:
    assert recorded["header"]["what"] == "genuine ArduRover SITL"
    assert recorded["autopilot_version"]["flight_sw_version"] == "4.7.0"
    assert recorded["feed"]["steady"], "the recording's lidar feed paused: its proximity figures are not steady state"


def test_bundled_sitl_does_what_the_genuine_one_did(recorded: dict[str, Any], bundled: dict[str, Any]) -> None:
    found = checks(recorded, bundled)
    assert found.checked > 200   # the whole record was compared, not a part that happened to be there
    assert found.found == [], "\n".join(found.found)


def test_the_comparison_sees_what_ardupilot_would_not_do(recorded: dict[str, Any], bundled: dict[str, Any]) -> None:
    """The differences the bundled SITL had before it was fixed, one at a time, are all caught."""
    cases: list[tuple[str, tuple[str, ...], Any]] = [
        ("GUID_TIMEOUT 1 s", ("guided_stop", "stop_text_after_s"), 1.0),
        ("SET_MODE acked", ("set_mode_message", "acks"), [{"command": 11, "result": 0}]),
        ("GUID_TIMEOUT answered", ("params", "set GUID_TIMEOUT 1 (unknown)", "replies_on"), ["A"]),
        ("range enforced", ("params", "set FS_TIMEOUT 0.5 (range 1..100)", "value"), 1.5),
        ("HOLD with manual input", ("heartbeat", "HOLD disarmed", "base_mode"), 65),
        ("broadcast to a silent channel", ("routing", "before_b_spoke", "b_got_companion_statustext"), True),
        ("RADIO_STATUS forwarded", ("routing", "after_both_spoke", "a_got_radio_status"), True),
        ("proximity FOV reported", ("proximity", "restream", "10", "horizontal_fov"), 0.7854),
        ("no-data sector dropped", ("proximity", "one_sector_stopped", "value_then"), None),
    ]
    for what, path, value in cases:
        doctored = copy.deepcopy(bundled)
        node = doctored
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
        assert compare(recorded, doctored), f"not caught: {what}"
