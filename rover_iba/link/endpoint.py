"""Connection strings as pymavlink and MAVProxy users write them.

``udp:PORT`` / ``udp:HOST:PORT`` / ``udpin:HOST:PORT``: listen (reply to whoever sends);
``udpout:HOST:PORT``: send to that address; ``tcp:HOST:PORT``: connect; ``DEVICE:BAUD`` or
``DEVICE,BAUD`` (or a bare device, 57600 baud as pymavlink assumes): a serial port. Unlike
pymavlink, ``udp:PORT`` listens on 127.0.0.1 only: rover-iba talks to mavlink-router or a SITL on
the same machine, and opening a port to the network must be asked for (``udpin:0.0.0.0:PORT``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from rover_iba.errors import ConfigError

DEFAULT_BAUD = 57600


class LinkKind(enum.Enum):
    UDP_LISTEN = "udpin"
    UDP_OUT = "udpout"
    TCP = "tcp"
    SERIAL = "serial"


@dataclass(frozen=True)
class Endpoint:
    kind: LinkKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind is LinkKind.SERIAL:
            return f"{self.device}:{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.kind.value}:{host}:{self.port}"


def _host(text: str, given: str, source: str) -> str:
    """The host part: an IPv6 address goes in brackets, which it loses here. An unbracketed one
    is refused whatever it looks like: ``udpout:fd00::1:2`` could be [fd00::1]:2 or fd00::1:2
    with the port forgotten."""
    if text.startswith("[") and text.endswith("]"):
        return text[1:-1]
    if ":" in text or "[" in text or "]" in text:
        raise ConfigError(source, "connect", f"an IPv6 address goes in brackets, [ADDRESS]:PORT; got {given!r}")
    return text


def _port(text: str, source: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise ConfigError(source, "connect", f"expected a port number, got {text!r}") from None
    if not 0 < port < 65536:
        raise ConfigError(source, "connect", f"expected a port 1..65535, got {port}")
    return port


def parse_endpoint(text: str, source: str = "--connect") -> Endpoint:
    """Parse a connection string; a bad one raises ConfigError naming what was expected."""
    s = text.strip()
    if not s:
        raise ConfigError(source, "connect", "expected udp:PORT, udpout:HOST:PORT, tcp:HOST:PORT or DEVICE:BAUD")
    scheme, sep, rest = s.partition(":")
    if sep and scheme in ("udp", "udpin", "udpout", "tcp"):
        if rest.startswith("[") and rest.endswith("]"):
            raise ConfigError(source, "connect", f"expected [ADDRESS]:PORT, the port is missing in {text!r}")
        host_text, _, port = rest.rpartition(":")
        host = _host(host_text, text, source)
        if scheme == "udpout" or scheme == "tcp":
            if not host:
                raise ConfigError(source, "connect", f"expected {scheme}:HOST:PORT, got {text!r}")
            kind = LinkKind.UDP_OUT if scheme == "udpout" else LinkKind.TCP
            return Endpoint(kind, host, _port(port, source))
        return Endpoint(LinkKind.UDP_LISTEN, host or "127.0.0.1", _port(port, source))
    if s.startswith("/") or s.upper().startswith("COM"):
        for mark in (",", ":"):
            device, sep, baud = s.rpartition(mark)
            if sep and baud.isdigit():
                b = int(baud)
                if not 50 <= b <= 10_000_000:
                    raise ConfigError(source, "connect", f"expected a baud rate, got {baud}")
                return Endpoint(LinkKind.SERIAL, device=device, baud=b)
        return Endpoint(LinkKind.SERIAL, device=s, baud=DEFAULT_BAUD)
    raise ConfigError(source, "connect",
                      f"expected udp:PORT, udpout:HOST:PORT, tcp:HOST:PORT or DEVICE:BAUD, got {text!r}")
