"""Connection URLs of the flight link: one parser for the MAVSDK and pymavlink spellings of an address.

`parse_url(url) -> Endpoint`; the Endpoint gives back either library's spelling. Pure, no sockets.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from flight.control.types import BadUrl

URL_FORMS = (
    "udpin://HOST:PORT or udpin:HOST:PORT (listen), udpout://HOST:PORT or udpout:HOST:PORT (send to), "
    "udp:HOST:PORT (pymavlink spelling of udpin), tcpout://HOST:PORT or tcp:HOST:PORT (connect to), "
    "tcpin://HOST:PORT or tcpin:HOST:PORT (listen), serial:///dev/ttyX:BAUD or /dev/ttyX[,BAUD] or COM3[,BAUD]"
)


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection URL, independent of how either library spells it."""

    kind: str  # udpin | udpout | tcpout | tcpin | serial
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600

    def mavsdk_url(self) -> str:
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"

    def pymavlink_url(self) -> str:
        if self.kind == "serial":
            return self.device
        spelling = {"udpin": "udpin", "udpout": "udpout", "tcpout": "tcp", "tcpin": "tcpin"}[self.kind]
        return f"{spelling}:{self.host}:{self.port}"


_NET = re.compile(r"^(?P<scheme>udpin|udpout|udp|tcpout|tcpin|tcp)(?::/{0,2}|://)(?P<host>[^:/]*):(?P<port>\d+)$")
_SERIAL_MAVSDK = re.compile(r"^serial://(?P<device>/?[^:]+)(?::(?P<baud>\d+))?$")
_SERIAL_PLAIN = re.compile(r"^(?P<device>/dev/[^,:]+|COM\d+)(?:[,:](?P<baud>\d+))?$")


def parse_url(url: str) -> Endpoint:
    """Parse a MAVSDK- or pymavlink-style URL; raise BadUrl naming the URL and the accepted forms."""
    if not isinstance(url, str) or not url.strip():
        raise BadUrl(f"bad connection URL {url!r}; accepted forms: {URL_FORMS}")
    text = url.strip()
    m = _NET.match(text)
    if m:
        scheme = m.group("scheme")
        host = m.group("host") or ("0.0.0.0" if scheme in ("udpin", "udp", "tcpin") else "")
        port = int(m.group("port"))
        if not host:
            raise BadUrl(f"bad connection URL {url!r}: missing host; accepted forms: {URL_FORMS}")
        if not 0 < port < 65536:
            raise BadUrl(f"bad connection URL {url!r}: port {port} outside 1..65535; accepted forms: {URL_FORMS}")
        kind = {"udp": "udpin", "tcp": "tcpout"}.get(scheme, scheme)
        return Endpoint(kind=kind, host=host, port=port)
    for pattern in (_SERIAL_MAVSDK, _SERIAL_PLAIN):
        m = pattern.match(text)
        if m:
            baud = int(m.group("baud") or 57600)
            return Endpoint(kind="serial", device=m.group("device"), baud=baud)
    raise BadUrl(f"bad connection URL {url!r}; accepted forms: {URL_FORMS}")

