"""Worst-case CAN bus load of the configured traffic (docs/can-protocol.md).

A classic base-format (11-bit) data frame with ``n`` data bytes has 47 + 8n bits
(SOF, id, RTR, IDE, r0, DLC, data, CRC, delimiters, ACK, EOF, intermission) of
which 34 + 8n are subject to bit stuffing, at worst one stuff bit per 4 bits
after the first: ``47 + 8n + floor((34 + 8n - 1) / 4)``; 135 bits for 8 bytes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from .errors import ConfigError


class BusloadError(ConfigError):
    """The configured traffic needs more of the bus than the limit allows."""


def frame_bits(n_bytes: int) -> int:
    """Worst-case length in bits of a classic 11-bit data frame with ``n_bytes`` (0..8) data bytes."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"classic CAN data length must be 0..8 bytes, got {n_bytes}")
    return 47 + 8 * n_bytes + (34 + 8 * n_bytes - 1) // 4


@dataclass(frozen=True)
class BusloadRow:
    message: str
    sender: str
    dlc: int
    bits: int
    period_s: float
    load: float  # fraction of the bitrate


@dataclass
class BusloadTable:
    bitrate: int
    rows: list[BusloadRow] = field(default_factory=list)
    by_sender: dict[str, float] = field(default_factory=dict)
    total: float = 0.0

    def format(self) -> str:
        """Plain-text table for logs and error messages."""
        lines = [f"bus load at {self.bitrate} bit/s (worst-case stuffing):"]
        for r in self.rows:
            lines.append(
                f"  {r.message:<20} {r.sender:<6} DLC {r.dlc}  {r.bits:>3} bit  every {r.period_s * 1e3:g} ms  {r.load * 100:6.2f} %"
            )
        for sender, load in self.by_sender.items():
            lines.append(f"  sent by {sender:<12} {load * 100:6.2f} %")
        lines.append(f"  total                {self.total * 100:6.2f} %")
        return "\n".join(lines)


def busload(db, periods_s: Mapping[str, float], bitrate: int) -> BusloadTable:
    """Load of each message (sent every ``periods_s[name]`` seconds), per sender node and in total."""
    if bitrate <= 0:
        raise ValueError(f"bitrate must be > 0, got {bitrate}")
    table = BusloadTable(bitrate=int(bitrate))
    for name, period in periods_s.items():
        message = db.get_message_by_name(name)
        if not period > 0:
            raise ValueError(f"{name}: period must be > 0 s, got {period}")
        bits = frame_bits(message.length)
        load = bits / period / bitrate
        sender = ",".join(message.senders) or "?"
        table.rows.append(BusloadRow(name, sender, message.length, bits, float(period), load))
        table.by_sender[sender] = table.by_sender.get(sender, 0.0) + load
        table.total += load
    return table


def check_busload(db, periods_s: Mapping[str, float], bitrate: int, limit: float) -> tuple[float, BusloadTable]:
    """Total load fraction and the table; :class:`BusloadError` if the total exceeds ``limit``."""
    table = busload(db, periods_s, bitrate)
    if table.total > limit:
        worst = sorted(table.rows, key=lambda r: r.load, reverse=True)[:3]
        top = ", ".join(f"{r.message} {r.load * 100:.1f} %" for r in worst)
        raise BusloadError(
            f"bus load {table.total * 100:.1f} % at {bitrate} bit/s exceeds the limit {limit * 100:g} % "
            f"(largest: {top}); raise the bitrate, lengthen periods or shorten DLCs"
        )
    return table.total, table


__all__ = ["frame_bits", "busload", "check_busload", "BusloadRow", "BusloadTable", "BusloadError"]
