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
import inspect
import os
import queue
import socket
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path

from fastcrc.crc16 import mcrf4xx
from pymavlink import mavutil

from modelfirst.hw.protocol import (
    M,  # (importing modelfirst.hw.protocol selects the MAVLink 2 dialect)
)

_HEADER = struct.Struct("<BBBBBBBHB")  # magic, length, incompat, compat, seq, sys, comp, id
_CRC = struct.Struct("<H")
_SIGNATURE_STAMP = struct.Struct("<BQ")  # link id, 48-bit timestamp (first 7 bytes)


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that is free on ``host`` now (the kernel's choice; another process may
    take it before it is used)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((host, 0))
        return probe.getsockname()[1]


def load_signing_key(path=None, *, env: str = "MODELFIRST_MAVLINK_KEY") -> bytes | None:
    """A 32-byte key: SHA-256 of a passphrase file's first line or of ``$env`` (None if neither)."""
    text = None
    if path is not None:
        text = Path(path).read_text().splitlines()[0].strip()
    elif os.environ.get(env):
        text = os.environ[env]
    return hashlib.sha256(text.encode()).digest() if text else None


class TelemetryLog:
    """Append-only .tlog writer (timestamped raw MAVLink frames, flushed per message;
    safe to call from several threads: stamps increase down the file)."""

    def __init__(self, path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "ab")
        self._lock = threading.Lock()
        self.errors = 0  # frames not logged: a failing log (a full disk) never stops the link
        self.error: str | None = None  # the first failure

    def write(self, frame: bytes):
        with self._lock:
            if self._file is None:
                self.errors += 1
                return
            try:
                self._file.write(struct.pack(">Q", int(time.time() * 1e6)) + frame)
                self._file.flush()
            except OSError as error:  # logging stops; sending and receiving go on
                self.errors, self.error, self._file = self.errors + 1, str(error), None

    def close(self):
        with self._lock:
            if self._file is not None:
                try:
                    self._file.close()
                except OSError as error:
                    self.error = self.error or str(error)
                self._file = None


class FrameEncoder:
    """The MAVLink 2 wire frame of one message type, from the arguments of pymavlink's
    ``<name>_encode`` (same order and defaults), without building a message object.

    A real-time step pays for every line of code it touches, cold (on this VM the
    first pack after 10 ms costs ~90 µs, warm ~5 µs): this path is one struct pack,
    one CRC and, when signing, one SHA-256. Frames are byte-identical to pymavlink's
    (the tests compare them).
    """

    def __init__(self, name: str):
        encode = getattr(M.MAVLink, f"{name}_encode")
        message = getattr(M, f"MAVLink_{name}_message")
        parameters = list(inspect.signature(encode).parameters.values())[1:]  # without self
        self.defaults = tuple(p.default for p in parameters)
        self.required = sum(p.default is inspect.Parameter.empty for p in parameters)
        arguments = [p.name for p in parameters]
        self.layout = tuple(  # (argument index, numeric array length or 0), in wire order
            (arguments.index(field), length if field_type != "char" else 0)
            for field, length, field_type in zip(
                message.ordered_fieldnames,
                message.array_lengths,
                [
                    message.fieldtypes[message.fieldnames.index(f)]
                    for f in message.ordered_fieldnames
                ],
                strict=True,
            )
        )
        self.payload = message.unpacker  # a struct.Struct in wire order
        self.msg_id = message.id
        self.crc_extra = bytes([message.crc_extra])

    def frame(self, mav, fields) -> bytes:
        """The frame of ``fields`` with ``mav``'s next sequence number and signing
        timestamp; neither is advanced (see :meth:`MavlinkLink.send`)."""
        if not self.required <= len(fields) <= len(self.defaults):
            raise TypeError(f"{len(fields)} fields for a message of {len(self.defaults)}")
        fields = fields + self.defaults[len(fields) :]
        values = []
        for index, length in self.layout:
            if length:
                values.extend(fields[index])
            else:
                values.append(fields[index])
        payload = self.payload.pack(*values).rstrip(b"\0") or b"\0"  # MAVLink 2 truncation
        signing = mav.signing if mav.signing.sign_outgoing else None
        body = _HEADER.pack(
            253,
            len(payload),
            M.MAVLINK_IFLAG_SIGNED if signing else 0,
            0,
            mav.seq,
            mav.srcSystem,
            mav.srcComponent,
            self.msg_id & 0xFFFF,
            self.msg_id >> 16,
        )
        body += payload
        body += _CRC.pack(mcrf4xx(body[1:] + self.crc_extra, 0xFFFF))
        if signing is None:
            return body
        body += _SIGNATURE_STAMP.pack(signing.link_id, signing.timestamp)[:7]
        return body + hashlib.sha256(signing.secret_key + body).digest()[:6]


def _transport_write(connection):
    """mavutil's ``write``, except for a ``udpout`` link: ``send`` on the UDP socket
    connected to its one peer (the kernel then skips the per-datagram route lookup,
    ~10 µs of a cold send on this VM)."""
    if isinstance(connection, mavutil.mavudp) and not (
        connection.udp_server or connection.broadcast
    ):
        host, port = connection.destination_addr
        connection.port.connect((socket.gethostbyname(host), port))
        return connection.port.send
    return connection.write


class MavlinkLink:
    """One MAVLink endpoint. ``poll()`` never blocks; ``send(name, *fields)`` encodes
    and signs (when a key is set) the frame and hands it to the link's writer thread,
    which writes it to the transport and to the log, in order. The caller never waits
    for a system call: on this VM a cold loopback ``sendto`` costs ~40 µs, a hand-over
    ~15 µs, and the frame is on the wire when the loop next releases the GIL (its sleep
    to the next tick). :meth:`close` sends what is queued first.

    ``on_written(frame, queued, written)`` is an instrumentation hook (``modelfirst bench
    hw`` uses it): called on the writer thread after each frame has reached the
    transport, with the ``time.perf_counter()`` [s] at which :meth:`send` queued it and
    at which the write returned. Keep it short; it must not raise.
    """

    def __init__(
        self,
        url: str,
        *,
        source_system: int = 255,
        source_component: int = 190,
        signing_key: bytes | None = None,
        require_signing: bool = False,
        log=None,
        on_written: Callable[[bytes, float, float], None] | None = None,
    ):
        self.connection = mavutil.mavlink_connection(
            url,
            source_system=source_system,
            source_component=source_component,
            autoreconnect=True,
            dialect="ardupilotmega",
        )
        self.mav = self.connection.mav
        self._write = _transport_write(self.connection)
        self.send_errors = 0  # frames the transport refused (no peer yet, device gone)
        self.log = TelemetryLog(log) if log is not None else None
        self.rejected = 0  # unsigned / badly signed messages dropped
        self._on_written = on_written
        self._prefetched: list | None = None  # parsed by prefetch(), for poll()
        self._encoders: dict[str, FrameEncoder] = {}
        self._outbox: queue.SimpleQueue = queue.SimpleQueue()
        self._writer = threading.Thread(target=self._drain, name="mavlink-writer", daemon=True)
        self._writer.start()
        self.signing = signing_key is not None
        if signing_key is not None:
            self.connection.setup_signing(
                signing_key,
                sign_outgoing=True,
                allow_unsigned_callback=None if require_signing else (lambda mav, msg_id: True),
            )

    def encode(self, name: str, *fields) -> bytes:
        """The frame ``send(name, *fields)`` would send now (nothing is sent or counted)."""
        if (encoder := self._encoders.get(name)) is None:
            encoder = self._encoders[name] = FrameEncoder(name)
        return encoder.frame(self.mav, fields)

    def send(self, name: str, *fields) -> bytes:
        """Queue the frame of ``<name>_encode(*fields)`` (pymavlink's argument order)
        for the writer; pymavlink's sequence number, counters and signing timestamp
        advance as if it had sent it. Returns the frame."""
        frame = self.encode(name, *fields)
        mav = self.mav
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)
        if mav.signing.sign_outgoing:
            mav.signing.timestamp += 1
        self._outbox.put((frame, time.perf_counter() if self._on_written is not None else None))
        return frame

    def _drain(self):
        """The writer thread: transport, then log, frame by frame, until ``None``."""
        while (item := self._outbox.get()) is not None:
            frame, queued_at = item
            try:
                self._write(frame)
            except Exception:  # whatever the transport raises, the writer goes on
                self.send_errors += 1
            else:
                if self._on_written is not None:
                    self._on_written(frame, queued_at, time.perf_counter())
            if self.log is not None:
                self.log.write(frame)

    def prefetch(self, limit: int = 200):
        """Read and parse what has arrived, for the next :meth:`poll` (a real-time loop
        calls it until its tick, so the tick pays neither for parsing nor for reading)."""
        if self._prefetched is None:
            self._prefetched = []
        self._prefetched.extend(self._read(limit))

    def poll(self, limit: int = 200) -> list:
        """Every message waiting (up to ``limit``), without blocking; bad frames are
        counted. After a :meth:`prefetch`, the prefetched messages: what arrived since
        comes with the next prefetch or poll."""
        if self._prefetched is not None:
            messages, self._prefetched = self._prefetched, None
            return messages
        return self._read(limit)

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
        """Send what is queued, then close the transport and the log."""
        if self._writer.is_alive():
            self._outbox.put(None)
            self._writer.join(timeout=5.0)
        self.connection.close()
        if self.log is not None:
            self.log.close()
