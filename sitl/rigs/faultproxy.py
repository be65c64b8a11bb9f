"""``rover-iba-faults``: a MAVLink UDP proxy between the SITL (or any autopilot) and the service
that loses, delays, jitters, duplicates, reorders and corrupts datagrams, and blacks the link out,
each direction on its own.

    rover-iba-sitl --world configs/worlds/paper.toml --out udp:127.0.0.1:14560 --speedup 5 &
    rover-iba-faults --listen 14560 --service 14550 --both loss=20,jitter_ms=50 --speedup 5 &
    rover-iba --connect udp:14550 --goal 52.4,0 --arm --speedup 5

Fault specs are ``key=value`` lists: ``loss`` (%), ``delay_ms``, ``jitter_ms`` (uniform, added
to the delay), ``duplicate`` (%), ``reorder`` (%: held back past the next datagrams),
``corrupt`` (%: one byte changed), ``blackout=START-END`` (simulated seconds since the proxy
started; several separated by ``;``). Times are simulated: with ``--speedup K`` a 50 ms delay is
50/K ms of wall time, so a sped-up run sees the same link a real one would. The deciding part,
:class:`FaultModel`, is pure and seeded.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import signal
import sys
import time
from collections import Counter
from dataclasses import dataclass, field, fields
from pathlib import Path

from rover_iba.mavlink.framing import FrameCodec


@dataclass(frozen=True)
class LinkFaults:
    loss: float = 0.0          # fraction 0..1
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    duplicate: float = 0.0     # fraction
    reorder: float = 0.0       # fraction
    corrupt: float = 0.0       # fraction
    blackouts: tuple[tuple[float, float], ...] = ()

    @classmethod
    def parse(cls, spec: str) -> LinkFaults:
        """``loss=20,jitter_ms=50,blackout=10-12;30-31`` (percentages for the fractions)."""
        values: dict[str, object] = {}
        names = {f.name for f in fields(cls)} - {"blackouts"}
        for part in filter(None, (p.strip() for p in spec.split(","))):
            key, sep, value = part.partition("=")
            key = key.strip()
            try:
                if not sep:
                    raise ValueError
                if key == "blackout":
                    windows = []
                    for w in value.split(";"):
                        a, b = (float(x) for x in w.split("-"))
                        if not 0 <= a < b:
                            raise ValueError
                        windows.append((a, b))
                    values["blackouts"] = tuple(windows)
                elif key in names:
                    v = float(value)
                    if key in ("loss", "duplicate", "reorder", "corrupt"):
                        if not 0 <= v <= 100:
                            raise ValueError
                        v /= 100.0
                    elif not 0 <= v <= 60_000:
                        raise ValueError
                    values[key] = v
                else:
                    raise KeyError(key)
            except KeyError:
                raise ValueError(f"unknown fault {key!r} (expected loss, delay_ms, jitter_ms, duplicate, reorder, "
                                 "corrupt, blackout)") from None
            except ValueError:
                raise ValueError(f"bad fault value {part!r}") from None
        return cls(**values)  # type: ignore[arg-type]

    def merged(self, other: LinkFaults) -> LinkFaults:
        """``other``'s non-default values over ours."""
        base = LinkFaults()
        return LinkFaults(**{f.name: getattr(other, f.name) if getattr(other, f.name) != getattr(base, f.name)
                             else getattr(self, f.name) for f in fields(LinkFaults)})


@dataclass
class FaultModel:
    """Decides each datagram's fate: a list of (delay in simulated seconds, bytes) to deliver."""

    faults: LinkFaults
    rng: random.Random = field(default_factory=lambda: random.Random(1))
    counts: Counter[str] = field(default_factory=Counter)
    _codec: FrameCodec = field(default_factory=lambda: FrameCodec(255, 190), repr=False)   # reads only

    def decide(self, data: bytes, t_s: float) -> list[tuple[float, bytes]]:
        f, r = self.faults, self.rng
        self.counts["in"] += 1
        if any(a <= t_s < b for a, b in f.blackouts):
            self.counts["blackout"] += 1
            self._stamp_blackout(data)
            return []
        if r.random() < f.loss:
            self.counts["lost"] += 1
            return []
        if r.random() < f.corrupt and data:
            b = bytearray(data)
            i = r.randrange(len(b))
            b[i] = (b[i] + r.randrange(1, 256)) % 256
            data = bytes(b)
            self.counts["corrupted"] += 1
        delay = (f.delay_ms + r.uniform(0.0, f.jitter_ms)) / 1000.0
        if r.random() < f.reorder:
            delay += (f.jitter_ms + 20.0) / 1000.0   # held back: later datagrams overtake it
            self.counts["reordered"] += 1
        out = [(delay, data)]
        if r.random() < f.duplicate:
            out.append((delay + r.uniform(0.0, max(f.jitter_ms, 1.0)) / 1000.0, data))
            self.counts["duplicated"] += 1
        self.counts["out"] += len(out)
        return out

    def _stamp_blackout(self, data: bytes) -> None:
        """The autopilot's own clock over what blackouts dropped: the least and greatest
        ``time_boot_ms`` in frames from an autopilot component (1) (``blackout_first_ms``,
        ``blackout_last_ms``; over every window, and the gaps between them, when there are
        several), so a test can measure a blackout in the autopilot's time, which a loaded machine
        does not stretch the way it stretches the proxy's wall-clock schedule. Frames it forwards
        for others (a ground station's) and the service's own are left out."""
        for m in self._codec.feed(data, datagram=True):   # never raises; a torn frame spoils no other
            ms = getattr(m, "time_boot_ms", None)
            if isinstance(ms, int) and m.get_srcComponent() == 1:
                first = self.counts.get("blackout_first_ms")
                self.counts["blackout_first_ms"] = ms if first is None else min(first, ms)
                self.counts["blackout_last_ms"] = max(self.counts.get("blackout_last_ms", ms), ms)


class _Side(asyncio.DatagramProtocol):
    def __init__(self, proxy: FaultProxy, name: str) -> None:
        self.proxy, self.name = proxy, name
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str | int, ...]) -> None:
        self.proxy.received(self.name, data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        self.proxy.send_errors += 1   # nobody listening (yet) on the other side


class FaultProxy:
    """UDP: the autopilot sends to ``listen_port``; datagrams go on to ``service`` from another
    socket, and the service's replies come back to that socket and go to the autopilot."""

    def __init__(self, listen_port: int, service: tuple[str, int], to_service: LinkFaults,
                 to_autopilot: LinkFaults, speedup: float = 1.0, seed: int = 1) -> None:
        self.listen_port, self.service, self.speedup = listen_port, service, speedup
        self.models = {"to_service": FaultModel(to_service, random.Random(seed)),
                       "to_autopilot": FaultModel(to_autopilot, random.Random(seed + 1))}
        self.autopilot: tuple[str, int] | None = None
        self.send_errors = 0
        self._t0 = time.monotonic()
        self._ap_side: _Side | None = None
        self._svc_side: _Side | None = None
        # per direction: when the last datagram went out, and the longest silence between two
        # (simulated ms, ``max_gap_ms`` in the stats): a starved SITL or proxy shows here, so a
        # test can tell a link that was really silent from a service that called it lost while
        # datagrams kept coming
        self._last_out: dict[str, float] = {}

    def now_s(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        _, self._ap_side = await loop.create_datagram_endpoint(lambda: _Side(self, "ap"),
                                                               local_addr=("127.0.0.1", self.listen_port))
        _, self._svc_side = await loop.create_datagram_endpoint(lambda: _Side(self, "svc"),
                                                                local_addr=("127.0.0.1", 0))
        sock = self._ap_side.transport.get_extra_info("sockname") if self._ap_side.transport else None
        if sock is not None:
            self.listen_port = int(sock[1])
        self._t0 = time.monotonic()

    def received(self, side: str, data: bytes, addr: tuple[str, int]) -> None:
        dest: tuple[str, int] | None
        if side == "ap":
            self.autopilot = addr
            model, out, dest = self.models["to_service"], self._svc_side, self.service
        else:
            model, out, dest = self.models["to_autopilot"], self._ap_side, self.autopilot
        if dest is None or out is None or out.transport is None:
            return
        loop = asyncio.get_running_loop()
        direction = "to_service" if side == "ap" else "to_autopilot"
        for delay_s, payload in model.decide(data, self.now_s()):
            transport = out.transport
            if delay_s <= 0:
                self._deliver(direction, transport, payload, dest)
            else:
                loop.call_later(delay_s / self.speedup, self._deliver, direction, transport, payload, dest)

    def _deliver(self, direction: str, transport: asyncio.DatagramTransport, data: bytes,
                 dest: tuple[str, int]) -> None:
        if transport.is_closing():
            return
        now = self.now_s()
        last = self._last_out.get(direction)
        # counted once both ends talk (the autopilot's boot, before the service is up, is no gap)
        if last is not None and len(self._last_out) == 2:
            counts = self.models[direction].counts
            counts["max_gap_ms"] = max(counts["max_gap_ms"], round(1000.0 * (now - last)))
        self._last_out[direction] = now
        transport.sendto(data, dest)

    def stats(self) -> dict[str, dict[str, int]]:
        return {k: dict(m.counts) for k, m in self.models.items()}

    def close(self) -> None:
        for side in (self._ap_side, self._svc_side):
            if side is not None and side.transport is not None:
                side.transport.close()


def _faults(text: str) -> LinkFaults:
    try:
        return LinkFaults.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="rover-iba-faults", description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", type=int, default=0, help="UDP port the autopilot sends to (0: a free one, printed)")
    p.add_argument("--service", type=int, required=True, help="UDP port the service listens on (127.0.0.1)")
    p.add_argument("--both", type=_faults, default=LinkFaults(), metavar="SPEC", help="faults in both directions")
    p.add_argument("--to-service", type=_faults, default=LinkFaults(), metavar="SPEC",
                   help="faults on autopilot -> service only (over --both)")
    p.add_argument("--to-autopilot", type=_faults, default=LinkFaults(), metavar="SPEC",
                   help="faults on service -> autopilot only (over --both)")
    p.add_argument("--speedup", type=float, default=1.0, help="the SITL's speedup: fault times are simulated")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--stats", type=Path, help="write the counts per direction (JSON) here at the end")
    args = p.parse_args(argv)
    if not 0 < args.speedup <= 100:
        p.error("--speedup: expected 0 < K <= 100")
    return asyncio.run(_serve(args))


async def _serve(args: argparse.Namespace) -> int:
    proxy = FaultProxy(args.listen, ("127.0.0.1", args.service), args.both.merged(args.to_service),
                       args.both.merged(args.to_autopilot), args.speedup, args.seed)
    try:
        await proxy.start()
    except OSError as exc:
        print(f"rover-iba-faults: {exc}", file=sys.stderr)
        return 1
    print(f"rover-iba-faults: udp:127.0.0.1:{proxy.listen_port} -> udp:127.0.0.1:{args.service}", flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await stop.wait()
    proxy.close()
    text = json.dumps(proxy.stats(), sort_keys=True)
    if args.stats:
        args.stats.write_text(text + "\n")
    print(f"rover-iba-faults: {text}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
