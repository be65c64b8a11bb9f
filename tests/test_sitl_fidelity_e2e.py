"""Re-record a genuine ArduRover SITL and hold it to tests/fixtures/ardupilot-rover-4.7.json.

Optional: runs only where ``ARDUPILOT_ROVER_SITL`` names the ``ardurover`` binary (defaults
files from ``ARDUPILOT_ROVER_DEFAULTS``, else ``rover.parm`` and ``rover-skid.parm`` beside it).
It shows the recording still says what ArduPilot does, so the bundled SITL's fidelity test
(tests/test_sitl_fidelity.py) compares against the truth. The SITL runs on free loopback ports
in a scratch directory and is ended by its PID (sitl/rigs/record_ardupilot.py).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from sitl.rigs.record_ardupilot import default_files, record_genuine
from tests.fidelity_compare import compare
from tests.test_sitl_fidelity import FIXTURE

BINARY = Path(os.environ.get("ARDUPILOT_ROVER_SITL", ""))


@pytest.mark.skipif(not os.environ.get("ARDUPILOT_ROVER_SITL") or not BINARY.is_file(),
                    reason="ARDUPILOT_ROVER_SITL is not set to an ardurover binary")
def test_genuine_sitl_still_does_what_was_recorded() -> None:
    recorded = json.loads(FIXTURE.read_text(encoding="utf-8"))
    gaps = []
    for _ in range(3):   # a run whose lidar feed paused (the host stalled the client) is recorded again
        again = record_genuine(BINARY, default_files(BINARY))
        gaps.append(again["feed"]["max_gap_s"])
        if again["feed"]["steady"]:
            break
    else:
        # what ArduPilot does after a feed pause is not what was recorded, by design: the host, not
        # ArduPilot, failed to give the scripted client its time, so there is nothing to compare
        pytest.skip(f"the host stalled the scripted client in 3 of 3 recordings (longest feed gaps {gaps} s, "
                    "steady means <= 0.4 s): not a measurement of ArduPilot")
    assert again["header"]["what"] == "genuine ArduRover SITL"
    found = compare(recorded, again)
    assert found == [], "\n".join(found)
