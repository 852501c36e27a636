"""The wire format of ``qcar-id live`` and ``qcar-id replay`` (docs/cli/live.md).

One UDP datagram per sample, in one of two layouts (``--format``):

* ``binary`` (little-endian, no padding): measurement packet
  ``u64 seq, f64 t, f64 channel...`` (``16 + 8 n`` bytes; the channels in
  the order ``--channels`` names them, SI units); estimate packet
  ``u64 seq, f64 t, f64 w, f64 w_dot, f64 F_t, f64 F_d, f64 proc_us, u32 flags``
  (60 bytes).
* ``text``: one ASCII CSV line per datagram, ``seq,t,channel...`` in, and
  ``seq,t,w,w_dot,F_t,F_d,proc_us,flags`` out, ``\\n``-terminated, numbers as
  Python's ``repr`` writes them (shortest round-trip).

``seq`` counts samples from 0 (one per sample period), ``t`` is the rig's time
stamp, s.  ``flags`` bits: :data:`FLAG_LIFTOFF` (static load + ``F_t`` <= 0),
:data:`FLAG_PREDICTED` (a lost sample: Kalman prediction or open-loop hold),
:data:`FLAG_SATURATED` (a channel at the stated full scale).
"""

from __future__ import annotations

import math
import socket
import struct
from dataclasses import dataclass
from urllib.parse import urlsplit

from ..errors import UsageError

__all__ = ["CHANNEL_CHOICES", "ESTIMATE", "FLAG_LIFTOFF", "FLAG_PREDICTED", "FLAG_SATURATED",
           "FORMATS", "Malformed", "WireFormat", "check_local", "parse_channels", "parse_udp"]

#: ``--format`` values.
FORMATS: tuple[str, ...] = ("binary", "text")
#: Channels a measurement packet may carry: both accelerations, optionally the control force.
CHANNEL_CHOICES: tuple[str, ...] = ("a_s", "a_u", "F_c")
#: Fields of an estimate packet after ``seq`` (SI units; ``proc_us`` in microseconds).
ESTIMATE: tuple[str, ...] = ("t", "w", "w_dot", "F_t", "F_d", "proc_us", "flags")
FLAG_LIFTOFF = 1
FLAG_PREDICTED = 2
FLAG_SATURATED = 4


class Malformed(ValueError):
    """A datagram that is no packet of the layout (wrong length, bad bytes)."""


def parse_udp(url: str, *, option: str = "--listen") -> tuple[str, int]:
    """``udp://HOST:PORT`` as ``(host, port)``.

    Raises
    ------
    UsageError
        Not a ``udp://HOST:PORT`` address (exit 2).
    """
    parts = urlsplit(str(url))
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme != "udp" or not parts.hostname or port is None or parts.path not in ("", "/"):
        raise UsageError(f"{option} {url!r}: give udp://HOST:PORT (e.g. udp://127.0.0.1:5005)")
    return parts.hostname, port


def check_local(host: str, *, option: str = "--listen") -> str:
    """The IPv4 address of ``host`` when it is loopback or an address of this machine.

    Raises
    ------
    UsageError
        A name that does not resolve, or an address that is not local (exit 2).
    """
    try:
        addr = socket.gethostbyname(host)
    except OSError as exc:
        raise UsageError(f"{option} {host!r}: cannot resolve: {exc}") from None
    if addr.startswith("127.") or addr == "0.0.0.0":
        return addr
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((addr, 0))  # only an address of a local interface can be bound
    except OSError:
        raise UsageError(f"{option} {host!r} ({addr}) is not a loopback address nor an address "
                         "of a local interface; listen on udp://127.0.0.1:PORT or on one of "
                         "this machine's addresses") from None
    finally:
        probe.close()
    return addr


def parse_channels(text: str | None) -> tuple[str, ...]:
    """``--channels a_s,a_u[,F_c]``: the channels of a measurement packet, in order.

    Raises
    ------
    UsageError
        A channel the estimators cannot use, a repeated one, ``a_s`` or ``a_u`` missing.
    """
    names = tuple(c.strip() for c in (text or "a_s,a_u").split(",") if c.strip())
    bad = [c for c in names if c not in CHANNEL_CHOICES]
    if bad:
        raise UsageError(f"--channels {text!r}: {', '.join(map(repr, bad))} is not a channel the "
                         f"estimators use; give a_s,a_u and optionally F_c, in the packet's order")
    if len(set(names)) != len(names) or not {"a_s", "a_u"} <= set(names):
        raise UsageError(f"--channels {text!r}: name a_s and a_u once each (and F_c at most once)")
    return names


@dataclass(frozen=True)
class WireFormat:
    """Packing and unpacking of measurement and estimate packets.

    Parameters
    ----------
    fmt : {"binary", "text"}
    channels : tuple of str
        The measurement channels in packet order (:func:`parse_channels`).
    """

    fmt: str = "binary"
    channels: tuple[str, ...] = ("a_s", "a_u")

    def __post_init__(self) -> None:
        if self.fmt not in FORMATS:
            raise UsageError(f"--format {self.fmt!r}: use {' or '.join(FORMATS)}")
        object.__setattr__(self, "_meas", struct.Struct("<Qd" + "d" * len(self.channels)))
        object.__setattr__(self, "_est", struct.Struct("<Q6dI"))

    @property
    def packet_bytes(self) -> int:
        """Length of a binary measurement packet, bytes."""
        return self._meas.size

    def pack(self, seq: int, t: float, values) -> bytes:
        """A measurement packet."""
        if self.fmt == "binary":
            return self._meas.pack(seq, t, *values)
        return (",".join([str(seq), repr(float(t)), *(repr(float(v)) for v in values)])
                + "\n").encode("ascii")

    def unpack(self, data: bytes) -> tuple[int, float, tuple[float, ...]]:
        """``(seq, t, values)`` of a measurement packet.

        Raises
        ------
        Malformed
            Wrong length, not ASCII, not numbers, a negative or non-integer ``seq``.
        """
        if self.fmt == "binary":
            if len(data) != self._meas.size:
                raise Malformed(f"{len(data)} bytes, not {self._meas.size}")
            seq, t, *vals = self._meas.unpack(data)
            return seq, t, tuple(vals)
        try:
            parts = data.decode("ascii").strip().split(",")
        except UnicodeDecodeError:
            raise Malformed("not ASCII") from None
        if len(parts) != 2 + len(self.channels):
            raise Malformed(f"{len(parts)} fields, not {2 + len(self.channels)}")
        try:
            seq = int(parts[0])
            t = float(parts[1])
            vals = tuple(float(p) for p in parts[2:])
        except ValueError:
            raise Malformed("not numbers") from None
        if seq < 0:
            raise Malformed("negative sequence number")
        return seq, t, vals

    def pack_estimate(self, seq: int, t: float, w: float, w_dot: float, F_t: float, F_d: float,
                      proc_us: float, flags: int) -> bytes:
        """An estimate packet."""
        if self.fmt == "binary":
            return self._est.pack(seq, t, w, w_dot, F_t, F_d, proc_us, flags)
        return (f"{seq},{t!r},{w!r},{w_dot!r},{F_t!r},{F_d!r},{proc_us:.3f},{flags}\n"
                .encode("ascii"))

    def unpack_estimate(self, data: bytes) -> tuple:
        """``(seq, t, w, w_dot, F_t, F_d, proc_us, flags)`` of an estimate packet."""
        if self.fmt == "binary":
            return self._est.unpack(data)
        p = data.decode("ascii").strip().split(",")
        return (int(p[0]), *(float(x) for x in p[1:7]), int(p[7]))


def finite(values) -> bool:
    """Whether every value is a finite number."""
    return all(math.isfinite(v) for v in values)
