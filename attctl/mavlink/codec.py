"""MAVLink 2 codec, signing (checked by attctl.mavlink.signing), tlog, over pymavlink and the dialect of
attctl.mavlink.dialect (re-exported here); the UDP links (attctl.mavlink.udp, plain sockets) beside them. Only
attctl.mavlink imports pymavlink.

Everything above this module (the daemon, the SITL server) deals in plain
values and pymavlink message objects returned from `decode()` (attribute
access, `get_type()`, `get_srcSystem()`), never in pymavlink imports.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from attctl.mavlink.dialect import (  # noqa: F401 - re-exported: the names the rest of attctl uses as mio.*
    ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET,
    COMPONENT_METADATA_ID,
    MAV,
    PROTOCOL_VERSION_ID,
    STANDARD_MODES_MESSAGES,
    AvailableModesMessage,
    AvailableModesMonitorMessage,
    ComponentMetadataMessage,
    CurrentModeMessage,
    MAVLinkMessage,
    ParamValueUint32Message,
    ProtocolVersionMessage,
    SetAttitudeTargetMessage,
    vehicle_type,
)
from attctl.mavlink.signing import IFLAG_SIGNED, SIGNATURE_LEN, SigningState


class MavCodec:
    """MAVLink 2 encoder/decoder for one link, optionally signing and checking signatures.

    `encode(name, *args)` packs a message by its lower-case name (e.g.
    "heartbeat") with the same positional arguments as pymavlink's
    `<name>_encode`; `decode(data)` returns the valid messages of a datagram
    and counts what it rejected (`bad_packets`, `bad_signatures`).

    Signing: `signing` is the `attctl.mavlink.signing.SigningState` shared by every link (one
    table of streams, one timestamp clock); `link_id` is this link's. pymavlink only
    packs and parses here: the signature of every incoming frame is checked by the
    shared state (signature first, then the stream's timestamp), never by pymavlink,
    whose check records a stream's timestamp before the signature is known to be good.
    A plain `signing_key` makes a private state (one link alone).
    """

    def __init__(self, sysid: int, compid: int, signing_key: bytes | None = None, link_id: int = 1,
                 sign_outgoing: bool = True, signing: SigningState | None = None) -> None:
        self._tx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._rx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._rx.robust_parsing = True
        self.sysid, self.compid = sysid, compid
        self.bad_packets = 0
        self.bad_signatures = 0
        if signing is None and signing_key is not None:
            signing = SigningState(signing_key)
        self.signing = signing
        self.signing_key = None if signing is None else signing.key
        self.link_id = link_id & 0xFF
        if signing is not None and sign_outgoing:
            self._tx.signing.secret_key = signing.key
            self._tx.signing.link_id = self.link_id
            self._tx.signing.sign_outgoing = True

    def encode(self, name: str, *args: Any, **kwargs: Any) -> bytes:
        """Pack message `name` (e.g. "attitude") and return the datagram bytes."""
        msg = getattr(self._tx, f"{name}_encode")(*args, **kwargs)
        return self.pack(msg)

    def pack(self, msg: MAVLinkMessage) -> bytes:
        """Pack an already-built message with our ids and sequence number (signed: with the clock's
        timestamp, never below the last one used on any link)."""
        if self._tx.signing.sign_outgoing and self.signing is not None:
            self._tx.signing.timestamp = self.signing.next_timestamp()
        buf = msg.pack(self._tx)
        self._tx.seq = (self._tx.seq + 1) % 256
        return bytes(buf)

    def decode(self, data: bytes) -> list[MAVLinkMessage]:
        """Valid messages of one datagram (bad bytes are counted and dropped). With signing, each
        message carries its signature state (`signature_state`)."""
        out = []
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises many kinds on hostile input
            self.bad_packets += 1
            self._reset_rx()
            return out
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.bad_packets += 1
                continue
            if self.signing is not None:
                state = self.signing.verify(bytes(m.get_msgbuf()), m.get_srcSystem(), m.get_srcComponent())
                m._attctl_signature = state
                if state not in ("signed", "unsigned"):
                    self.bad_signatures += 1
            out.append(m)
        # A datagram carries whole packets: a leftover fragment is a bad packet and
        # must never leak into the next datagram.
        if len(self._rx.buf) - self._rx.buf_index > 0:
            self.bad_packets += 1
        self._reset_rx()
        return out

    def _reset_rx(self) -> None:
        self._rx.buf = bytearray()
        self._rx.buf_index = 0
        self._rx.expected_length = mavlink.HEADER_LEN_V1 + 2
        self._rx.have_prefix_error = False

    @staticmethod
    def is_signed(msg: MAVLinkMessage) -> bool:
        """True when the message carried a valid, fresh signature (checked by decode)."""
        return getattr(msg, "_attctl_signature", None) == "signed"

    @staticmethod
    def signature_state(msg: MAVLinkMessage) -> str:
        """'signed' (valid and fresh), 'unsigned', or 'bad' (wrong key, replayed or stale)."""
        state = getattr(msg, "_attctl_signature", None)
        if state is None:  # decoded without signing: only the header says whether it was signed
            hdr = getattr(msg, "_header", None)
            return "bad" if getattr(hdr, "incompat_flags", 0) & 1 else "unsigned"
        return state if state in ("signed", "unsigned") else "bad"

    @staticmethod
    def signature_reason(msg: MAVLinkMessage) -> str:
        """Why a signed message was refused ('bad_signature', 'replayed', 'stale'), or its state."""
        return str(getattr(msg, "_attctl_signature", "unsigned"))


def strip_signature(frame: bytes) -> bytes:
    """A signed MAVLink 2 frame without its signature (flag cleared, CRC recomputed), for logs: the spec
    asks that signatures be stripped before a packet is logged. Anything else is returned unchanged."""
    if len(frame) < 12 + SIGNATURE_LEN or frame[0] != 0xFD or not frame[2] & IFLAG_SIGNED:
        return bytes(frame)
    n = frame[1]
    end = 10 + n
    msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    cls = mavlink.mavlink_map.get(msgid)
    if cls is None or len(frame) != end + 2 + SIGNATURE_LEN:
        return bytes(frame)
    body = bytearray(frame[1:end])
    body[1] &= ~IFLAG_SIGNED & 0xFF
    crc = _mcrf4xx(bytes([cls.crc_extra]), _mcrf4xx(bytes(body)))
    return b"\xfd" + bytes(body) + struct.pack("<H", crc)


class TlogWriter:
    """Record raw MAVLink packets as a .tlog: each packet is preceded by a
    big-endian uint64 of microseconds since the Unix epoch (what mavlogdump.py
    and MAVExplorer read). Signatures are stripped (`strip_signature`)."""

    def __init__(self, path: str | Path) -> None:
        self._f = open(path, "ab")  # noqa: SIM115 — kept open for the daemon's lifetime
        self.packets = 0

    def write(self, data: bytes, wall_time: float | None = None) -> None:
        """One packet, its signature stripped (spec: signed packets are logged without their signature)."""
        t = time.time() if wall_time is None else wall_time
        self._f.write(struct.pack(">Q", int(t * 1e6)) + strip_signature(data))
        self.packets += 1

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.flush()
        self._f.close()


# --- SITL helpers -------------------------------------------------------------
# Pre-built MAVLink 2 packing/parsing for hot paths (the SITL's lockstep loop and
# its benchmark client). They produce and accept exactly what pymavlink does for
# unsigned MAVLink 2 frames (trailing-zero payload truncation, CRC with crc_extra),
# at a fraction of the cost, because nothing is looked up or allocated per call
# beyond the output bytes. Values are given in *wire order* (pymavlink's
# `ordered_fieldnames`, arrays flattened): see `wire_fields()`.

try:  # pymavlink itself uses fastcrc when it is installed
    from fastcrc import crc16 as _fastcrc16

    _mcrf4xx = _fastcrc16.mcrf4xx
except Exception:  # pragma: no cover - fallback without fastcrc
    from pymavlink.generator.mavcrc import x25crc as _x25crc

    def _mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
        c = _x25crc()
        c.crc = crc
        c.accumulate(data)
        return c.crc


def _message_class(name: str) -> Any:
    cls = getattr(mavlink, f"MAVLink_{name.lower()}_message", None)
    if cls is None:
        raise ValueError(f"unknown MAVLink message {name!r}")
    return cls


def wire_fields(name: str) -> list[tuple[str, int]]:
    """(field, element count) of message `name` in wire order (what fast packers take, flattened)."""
    cls = _message_class(name)
    return [(f, max(1, n)) for f, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True)]


class FastEncoder:
    """Unsigned MAVLink 2 packing with pre-built headers for one (sysid, compid).

    `packer(name)` returns `pack(*values) -> bytes`, values in wire order
    (`wire_fields(name)`), one sequence counter shared by all packers.
    """

    def __init__(self, sysid: int, compid: int) -> None:
        self.sysid, self.compid = int(sysid), int(compid)
        self.seq = 0

    def packer(self, name: str) -> Callable[..., bytes]:
        cls = _message_class(name)
        st = struct.Struct(cls.unpacker.format)
        crc_extra = bytes([cls.crc_extra])
        msgid = cls.id
        tail = bytes([self.compid, msgid & 0xFF, (msgid >> 8) & 0xFF, (msgid >> 16) & 0xFF])
        hdr = struct.Struct("<BBBBB")
        crc_st = struct.Struct("<H")
        enc = self
        sysid = self.sysid

        def pack(*values: Any) -> bytes:
            payload = st.pack(*values).rstrip(b"\x00") or b"\x00"
            seq = enc.seq
            enc.seq = (seq + 1) & 0xFF
            body = hdr.pack(len(payload), 0, 0, seq, sysid) + tail + payload
            crc = _mcrf4xx(crc_extra, _mcrf4xx(body))
            return b"\xfd" + body + crc_st.pack(crc)

        return pack


class FastDecoder:
    """Parse datagrams holding exactly one unsigned MAVLink 2 frame of one message type.

    `parse(data)` returns (sysid, compid, values in wire order) or None when the
    datagram is anything else (another message, several frames, signed, bad
    CRC, truncated...): callers then fall back to `MavCodec.decode`, which
    classifies and counts it.
    """

    def __init__(self, name: str) -> None:
        cls = _message_class(name)
        self.msgid = cls.id
        self._st = struct.Struct(cls.unpacker.format)
        self._size = self._st.size
        self._crc_extra = bytes([cls.crc_extra])
        self._id_bytes = bytes([self.msgid & 0xFF, (self.msgid >> 8) & 0xFF, (self.msgid >> 16) & 0xFF])

    def parse(self, data: bytes) -> tuple[int, int, tuple] | None:
        n = len(data)
        if n < 12 or data[0] != 0xFD:
            return None
        plen = data[1]
        if n != plen + 12 or data[2] != 0 or data[7:10] != self._id_bytes or plen > self._size or plen == 0:
            return None
        end = 10 + plen
        crc = _mcrf4xx(self._crc_extra, _mcrf4xx(data[1:end]))
        if data[end] != (crc & 0xFF) or data[end + 1] != (crc >> 8):
            return None
        payload = data[10:end]
        if plen < self._size:
            payload = payload + bytes(self._size - plen)
        return data[5], data[6], self._st.unpack(payload)
