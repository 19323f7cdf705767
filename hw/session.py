"""The hardware session API: where a session talks and how it ends."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class HardwareLink:
    """Where a hardware session talks: a mavutil URL, an optional signing key, a .tlog path."""

    url: str
    signing_key: bytes | None = None
    tlog: str | None = None
