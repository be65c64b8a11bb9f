"""The bundled SITL in the scripted client's own process, one physics step per client pump.

:func:`lockstep_wire` builds the same :class:`sitl.server.Server` and :class:`sitl.autopilot.Autopilot`
that ``rover-iba-sitl`` runs, with two in-memory datagram links in place of ``--out udp:...``,
and a :class:`~sitl.rigs.fidelity_link.Wire` whose every pump delivers what the client sent,
advances simulated time by one step and collects what the vehicle sent. Nothing waits on the
wall clock, so a busy host changes no figure the client records: the fidelity test's run of the
bundled SITL is the same every time.
"""

from __future__ import annotations

from rover_iba.config import RoverConfig
from rover_iba.world import World
from sitl.autopilot import Autopilot, BootTimes
from sitl.links import Link
from sitl.params import ParamStore
from sitl.rigs.fidelity_link import MemoryChannel, Wire
from sitl.server import Server


class MemoryLink(Link):
    """A vehicle link whose datagrams land in a :class:`MemoryChannel`."""

    datagram = True

    def __init__(self, link_id: int, system_id: int, channel: MemoryChannel) -> None:
        super().__init__(link_id, f"memory:{channel.name}", system_id)
        self.channel = channel

    def write(self, data: bytes) -> None:
        self.channel.from_autopilot.append(data)


def lockstep_wire(world: World, params: dict[str, float], boot: BootTimes | None = None,
                  config: RoverConfig | None = None, physics_hz: float = 50.0) -> tuple[Wire, Server]:
    """A wire to a bundled SITL in this process (channels "A" and "B"), and its server."""
    store = ParamStore()
    for name, value in params.items():
        if (why := store.override(name, value)) is not None:
            raise ValueError(f"{name}={value}: {why}")
    ap = Autopilot(world, config or RoverConfig(), store, boot or BootTimes.like_ardupilot())
    server = Server(ap, speedup=1.0, physics_hz=physics_hz)
    channels = {name: MemoryChannel(name) for name in ("A", "B")}
    links = {}
    for link_id, (name, ch) in enumerate(channels.items(), start=1):
        links[name] = MemoryLink(link_id, ap.system_id, ch)
        server.attach(links[name])

    def step() -> None:
        for name, ch in channels.items():
            sent, ch.to_autopilot = ch.to_autopilot, []
            for datagram in sent:
                server.receive(links[name], datagram)
        server.sim_step()

    return Wire(dict(channels), stepper=step), server
