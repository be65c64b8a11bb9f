"""The control tick's safety gates, in the order the service runs them (docs/reliability.md).

Each is one small class with its own state and tests; each passes the tick on or stops the rover
with a reason (the STATUSTEXT and MQTT event). Adding a failsafe means adding a gate.

1. :class:`OrdersGate`: goals and commands from outside, before anything needs fresh data
2. :class:`LinkGate`: nothing heard from the autopilot
3. :class:`PilotGate`: the pilot took the rover (out of the autopilot's drive mode, or disarmed)
4. :class:`StallGate`: this process was stopped or starved
5. :class:`StaleGate`: pose or ranges too old
6. :class:`PauseGate`: the operator's stop / resume
7. :class:`PoseGate`: a pose that jumps or holds still while driving
8. :class:`RangeGate`: the most cautious honest scan
then the planner, then
9. :class:`LifetimeGate`: the command slowed until it is safe to run to the autopilot's timeout.
"""

from rover_iba.gates.lifetime import LifetimeGate
from rover_iba.gates.link import LinkGate
from rover_iba.gates.orders import OrdersGate
from rover_iba.gates.pause import PauseGate
from rover_iba.gates.pilot import PilotGate
from rover_iba.gates.pipeline import Pipeline
from rover_iba.gates.pose import PoseGate
from rover_iba.gates.ranges import RangeGate
from rover_iba.gates.stale import StaleGate
from rover_iba.gates.stall import StallGate
from rover_iba.gates.tick import PASS, Announcer, End, Gate, NewGoal, Pass, Stop, Tick, Verdict

__all__ = ["PASS", "Announcer", "End", "Gate", "LifetimeGate", "LinkGate", "NewGoal", "OrdersGate", "Pass",
           "PauseGate", "PilotGate", "Pipeline", "PoseGate", "RangeGate", "StaleGate", "StallGate", "Stop", "Tick",
           "Verdict"]
