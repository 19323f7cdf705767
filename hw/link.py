"""A MAVLink 2 link on pymavlink: non-blocking receive, logged sends, signing, tlog.

Connection strings are ``mavutil``'s: ``udpin:0.0.0.0:14550`` (listen),
``udpout:192.168.1.10:14550``, ``tcp:127.0.0.1:5760``, ``/dev/ttyUSB0,57600``.

The telemetry log is the standard ``.tlog`` format read by pymavlink's
``mavlogdump.py``: each message, sent or received, prefixed by its 8-byte
big-endian timestamp in microseconds; every write is flushed, so nothing is
lost on Ctrl-C.
"""

from __future__ import annotations

import hashlib
import os
import struct
import time
from pathlib import Path

from pymavlink import mavutil

import hw.protocol  # noqa: F401  (selects the MAVLink 2 dialect before any connection)


def load_signing_key(path=None, *, env: str = "MODELFIRST_MAVLINK_KEY") -> bytes | None:
    """A 32-byte key: SHA-256 of a passphrase file's first line or of ``$env`` (None if neither)."""
    text = None
    if path is not None:
        text = Path(path).read_text().splitlines()[0].strip()
    elif os.environ.get(env):
        text = os.environ[env]
    return hashlib.sha256(text.encode()).digest() if text else None


class TelemetryLog:
    """Append-only .tlog writer (timestamped raw MAVLink frames, flushed per message)."""

    def __init__(self, path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "ab")

    def write(self, frame: bytes, stamp: float | None = None):
        usec = int((time.time() if stamp is None else stamp) * 1e6)
        self._file.write(struct.pack(">Q", usec) + frame)
        self._file.flush()

    def close(self):
        self._file.close()


class MavlinkLink:
    """One MAVLink endpoint. ``poll()`` never blocks; ``send(name, *fields)`` packs,
    signs (when a key is set) and logs."""

    def __init__(
        self,
        url: str,
        *,
        source_system: int = 255,
        source_component: int = 190,
        signing_key: bytes | None = None,
        require_signing: bool = False,
        log=None,
    ):
        self.connection = mavutil.mavlink_connection(
            url,
            source_system=source_system,
            source_component=source_component,
            autoreconnect=True,
            dialect="ardupilotmega",
        )
        self.mav = self.connection.mav
        self.log = TelemetryLog(log) if log is not None else None
        self.rejected = 0  # unsigned / badly signed messages dropped
        self._prefetched: list = []
        self.signing = signing_key is not None
        if signing_key is not None:
            self.connection.setup_signing(
                signing_key,
                sign_outgoing=True,
                allow_unsigned_callback=None if require_signing else (lambda mav, msg_id: True),
            )

    def send(self, name: str, *fields):
        """Encode ``<name>_encode(*fields)``, send it and log it; returns the message."""
        message = getattr(self.mav, f"{name}_encode")(*fields)
        self.mav.send(message)
        if self.log is not None:
            self.log.write(message.get_msgbuf())
        return message

    def prefetch(self, limit: int = 200):
        """Read and parse what has arrived, for the next :meth:`poll` (a real-time loop
        calls it while it waits for its tick, so the tick does not pay for parsing)."""
        self._prefetched.extend(self._read(limit))

    def poll(self, limit: int = 200) -> list:
        """Every message waiting (up to ``limit``, after the prefetched ones), without
        blocking; bad frames are counted."""
        messages, self._prefetched = self._prefetched, []
        return messages + self._read(limit)

    def _read(self, limit) -> list:
        messages = []
        for _ in range(limit):
            try:
                message = self.connection.recv_msg()  # non-blocking: None when empty
            except (OSError, ValueError, struct.error):
                self.rejected += 1
                continue
            if message is None:
                break
            if message.get_type() == "BAD_DATA":
                self.rejected += 1
                continue
            if self.log is not None:
                self.log.write(message.get_msgbuf())
            messages.append(message)
        return messages

    def close(self):
        self.connection.close()
        if self.log is not None:
            self.log.close()
