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


# 60-100 s of a two-core machine for a binary that does not change from run to run: beyond make
# test's budget, run by make test-rest and .ci/run
@pytest.mark.beyond_budget
@pytest.mark.skipif(not os.environ.get("ARDUPILOT_ROVER_SITL") or not BINARY.is_file(),
                    reason="ARDUPILOT_ROVER_SITL is not set to an ardurover binary")
def test_genuine_sitl_still_does_what_was_recorded() -> None:
    recorded = json.loads(FIXTURE.read_text(encoding="utf-8"))
    # Recorded at x2: the feed's 0.4 s steadiness bound is simulated time (the 0.1 s sweep period
    # included), so the scripted client may be stalled about 0.15 s of wall time, twice what it may
    # at x4. At x4 three tries in a row were stalled on the
    # 2-core machine, 0.40-0.46 s simulated, and spent 99 s before the skip; x10 and x4
    # recordings agreed (tests/fidelity_compare.py), the speed-up is not what is compared.
    again = record_genuine(BINARY, default_files(BINARY), speedup=2.0)
    if not again["feed"]["steady"]:
        # what ArduPilot does after a feed pause is not what was recorded, by design: the host, not
        # ArduPilot, failed to give the scripted client its time, so there is nothing to compare
        pytest.skip(f"the host stalled the scripted client (longest feed gap {again['feed']['max_gap_s']} s "
                    "simulated at x2, steady means <= 0.4 s): not a measurement of ArduPilot")
    assert again["header"]["what"] == "genuine ArduRover SITL"
    found = compare(recorded, again)
    assert found == [], "\n".join(found)
