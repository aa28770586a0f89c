"""The MAVLink parameter protocol (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET → PARAM_VALUE).

PX4's `mavlink_parameters.cpp` counterpart. `ParamService` holds the live settings
(`attctl.params.table.LiveSettings`, replaced — never mutated — on every accepted write, its
`version` bumped so the controller picks the change up on the next tick). Every value is
MAV_PARAM_TYPE_REAL32. The receiver hands over only messages whose target_system is ours exactly
(PX4's check).

Who is answered, and how (`Peer.admitted`: the link's configured remote or an admitted peer; else a
stranger, whose answers are limited to twice the bytes it sent by `attctl.gcs.links.GcsLink.send`):
- PARAM_REQUEST_LIST: the whole list, to the requester only, paced — `pump` sends a few values per call
  on each link while its byte budget allows (PX4 sends up to 20 per iteration within the link's rate);
  a stranger's request is refused (counted in `param_list_refused`): the list is ~60 times its size.
- PARAM_REQUEST_READ: the value to the requester at once; an admitted requester's read is also
  announced to every other target of both links (PARAM_VALUE is the protocol's broadcast, so that every
  ground station's copy stays current).
- PARAM_SET: an accepted write is answered to the requester, announced to every other target of both
  links (at the next `pump`, once however many writes came meanwhile), said once per second per parameter
  (STATUSTEXT and log line) and persisted; a refused one is answered with the unchanged value and a
  STATUSTEXT saying why (rate-limited likewise). The stream rates ATC_SR_* are every link's default
  rates, global and persisted: only an admitted sender may set them (a stranger's write is refused).

Stream rates per link: MAV_CMD_SET_MESSAGE_INTERVAL gives the link it came in on a rate of its own
(`LinkSchedule.overrides`, not persisted, as a command's rate in PX4); on that link ATC_SR_* reads as
that rate (`value_on`). An accepted PARAM_SET ATC_SR_* clears every link's own rate for that stream.

Storage (attctl.params.store): every accepted write is persisted — the values that differ
from the defaults (the configuration's) — and MAV_CMD_PREFLIGHT_STORAGE reloads (param1 = 0),
saves (1) or resets to the defaults (2, and 4 "reset all"), as PX4's commander does; every
parameter whose value changed is announced to all ground stations.
"""

from __future__ import annotations

import struct
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path

from attctl.config.sections import STREAMS
from attctl.control.events import EventSink, Result, Severity
from attctl.gcs.links import GcsLink, GcsLinks, Peer
from attctl.gcs.metadata import mavlink_crc32
from attctl.gcs.notices import NoticeGate
from attctl.mavlink import codec as mio
from attctl.params.store import ParamStore, ParamStoreError
from attctl.params.table import PARAM_INDEX, PARAMS, LiveSettings, ParamError, get_param, set_param

MAV = mio.MAV
STREAM_PARAM = {sp.name: sp.param for sp in STREAMS}
_PARAM_STREAM = {sp.param: sp.name for sp in STREAMS}
#: PARAM_VALUE messages one `pump` call sends per link at most.
PARAMS_PER_CALL = 4
#: Bytes of one PARAM_VALUE datagram (signed: 13 more), for the budget check before it is built.
PARAM_VALUE_BYTES = 37 + 13
#: The parameter file is written at most once per this many seconds (a flood of writes costs two a second).
PERSIST_INTERVAL = 0.5


#: PX4's cache-check pseudo-parameter: the first PARAM_VALUE of a list (index −1, MAV_PARAM_TYPE_UINT32).
HASH_PARAM = "_HASH_CHECK"
#: The list position of the hash (ParamOut.lists values; 0.. are PARAMS' indices).
HASH_POSITION = -1


def hash_check(values: Mapping[str, float]) -> int:
    """`_HASH_CHECK` of the parameter set {name: value}: the CRC (PX4's crc32part, from 0) over every name's bytes and
    its float32 value's 4 bytes (little-endian), names in sorted order. PX4's `param_hash_check`
    (src/lib/parameters/parameters.cpp) walks its table, which is sorted by name; QGC's
    `ParameterManager::_tryCacheHashLoad` walks its cache, a QMap (sorted by name), the same way: when the two
    agree QGC loads its cache instead of waiting for the whole list."""
    crc = 0
    for name in sorted(values):
        crc = mavlink_crc32(name.encode(), crc)
        crc = mavlink_crc32(struct.pack("<f", values[name]), crc)
    return crc


def param_name(raw: bytes | str) -> str:
    """A param_id field (bytes or str, NUL-padded to 16) → the name."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()


class PacedStore:
    """A `ParamStore` whose background writes are paced: `save_soon(values)` hands the values (a callable,
    evaluated only then) to the store's writer thread at once when the last hand-over is PERSIST_INTERVAL
    s old, else keeps them waiting; `pump(now)` hands waiting values over once the interval has passed,
    and `flush` / `close` at once, so nothing is lost. Everything else is the store's."""

    def __init__(self, store: ParamStore, clock: Callable[[], float] = time.monotonic) -> None:
        self.inner = store
        self.clock = clock
        self._waiting: Callable[[], Mapping[str, float]] | None = None
        self._last = -1e18

    @property
    def path(self) -> Path:
        return self.inner.path

    @property
    def errors(self) -> list[str]:
        return self.inner.errors

    def load(self) -> dict[str, float]:
        return self.inner.load()

    def check_writable(self) -> None:
        self.inner.check_writable()

    def save_soon(self, values: Callable[[], Mapping[str, float]]) -> None:
        self._waiting = values
        self.pump(self.clock())

    def pump(self, now: float) -> None:
        if self._waiting is not None and now - self._last >= PERSIST_INTERVAL:
            self._hand_over(now)

    def _hand_over(self, now: float) -> None:
        if self._waiting is not None:
            values, self._waiting, self._last = self._waiting, None, now
            self.inner.save_async(values())

    def flush(self, timeout: float = 5.0) -> bool:
        """Hand over what waits, then wait (≤ timeout s) until it is written."""
        self._hand_over(self.clock())
        return self.inner.flush(timeout)

    def close(self, timeout: float = 5.0) -> None:
        """Hand over what waits, write it, stop the writer thread."""
        self._hand_over(self.clock())
        self.inner.close(timeout)


class ParamService:
    """Answers the parameter protocol on the GCS links; `live` is the current LiveSettings. `store` is
    used through a `PacedStore`."""

    def __init__(self, live: LiveSettings, links: GcsLinks, events: EventSink,
                 log: Callable[[str], None], control_time: Callable[[], float],
                 store: ParamStore | None = None) -> None:
        self.defaults = live
        self.live = live
        self.store = None if store is None else PacedStore(store)
        self.links = links
        self.events = events
        self.log = log
        self.control_time = control_time
        self.counters: Counter[str] = Counter()
        self.gate = NoticeGate()

    def value_on(self, link: GcsLink | None, name: str) -> float:
        """Parameter `name` as `link` reports it: a stream rate the link has set for itself, else the value."""
        stream = _PARAM_STREAM.get(name)
        if link is not None and stream is not None and stream in link.schedule.overrides:
            return float(link.schedule.overrides[stream])
        return get_param(self.live, name)

    def _value_args(self, link: GcsLink | None, name: str) -> tuple:
        return (name.encode(), self.value_on(link, name), MAV.MAV_PARAM_TYPE_REAL32, len(PARAMS),
                PARAM_INDEX[name])

    def hash_args(self, link: GcsLink | None) -> tuple:
        """PARAM_VALUE `_HASH_CHECK` (param_value_uint32) of the values as `link` reports them."""
        values = {p.name: self.value_on(link, p.name) for p in PARAMS}
        return (HASH_PARAM.encode(), hash_check(values), MAV.MAV_PARAM_TYPE_UINT32, len(PARAMS), 0xFFFF)

    def reply_value(self, now: float, peer: Peer, name: str) -> None:
        """PARAM_VALUE of `name` (as the requester's link reports it) to the requester alone."""
        peer.reply(now, "param_value", *self._value_args(peer.link, name))

    def on_request_list(self, now: float, peer: Peer) -> None:
        if not peer.admitted:
            self.counters["param_list_refused"] += 1
            if self.gate.allow(now, "list"):
                self.log(f"PARAM_REQUEST_LIST from {peer.addr[0]}:{peer.addr[1]} refused: not a ground station "
                         "of this link (it sends no HEARTBEAT, or the link's places are taken)")
            return
        peer.link.param_out.request_list(peer.addr)

    def on_request_read(self, now: float, peer: Peer, param_id: bytes | str, param_index: int) -> None:
        name = param_name(param_id)
        if param_index < 0 and name == HASH_PARAM:  # PX4 answers this too (older QGCs ask for it)
            peer.reply(now, "param_value_uint32", *self.hash_args(peer.link))
            return
        if param_index >= 0:
            name = PARAMS[param_index].name if param_index < len(PARAMS) else ""
        if name in PARAM_INDEX:
            self.reply_value(now, peer, name)
            if peer.admitted:
                self.links.announce(name, peer)
        else:
            self.counters["param_unknown"] += 1
            self.gate.emit(self.events, now, "param", "unknown", f"Unknown parameter {name[:20]!r}")

    def on_set(self, now: float, peer: Peer, param_id: bytes | str, value: float) -> None:
        name = param_name(param_id)
        if name == HASH_PARAM:  # QGC: "my cache matches your hash, stop the list" (PX4: no answer either)
            peer.link.param_out.lists.pop(peer.addr, None)
            return
        stream = _PARAM_STREAM.get(name)
        if stream is not None and not peer.admitted:
            self.counters["param_refused"] += 1
            self.counters["param_refused_not_peer"] += 1
            self.gate.emit(self.events, now, "param", name,
                           f"{name}: stream rates are set by a ground station of the link only")
            self.reply_value(now, peer, name)
            return
        try:
            self.live = set_param(self.live, name, float(value))
        except ParamError as exc:
            self.counters["param_refused"] += 1
            self.gate.emit(self.events, now, "param", name if name in PARAM_INDEX else "unknown", str(exc))
            if name in PARAM_INDEX:
                self.reply_value(now, peer, name)
            return
        if stream is not None:  # the parameter is every link's rate now
            for lk in self.links:
                lk.schedule.overrides.pop(stream, None)
        if self.gate.allow(now, "set", name):
            self.events.emit(now, f"{name} = {get_param(self.live, name):g}")
            self.log(f"parameter {name} set at t={self.control_time():.4f} s, applied from the next tick")
        self.reply_value(now, peer, name)
        self.links.announce(name, peer)
        self.persist()

    def pump(self, now: float) -> None:
        """Send what the links owe (announcements first, then lists), PARAMS_PER_CALL per link at most,
        while each link's budget has room; hand a waiting parameter-file write over when it is due."""
        if self.store is not None:
            self.store.pump(now)
        for lk in self.links:
            if lk.udp is None:
                continue
            for _ in range(PARAMS_PER_CALL):
                if not (self._announce_one(now, lk) if lk.param_out.announce else self._list_one(now, lk)):
                    break

    def _announce_one(self, now: float, lk: GcsLink) -> bool:
        """The next announcement to every target of `lk` but the one that has it; False when over budget."""
        targets = lk.targets(now)
        if not lk.budget.available(now, len(targets) * PARAM_VALUE_BYTES):
            return False
        q = lk.param_out.announce
        name, skip = next(iter(q.items()))
        del q[name]
        args = self._value_args(lk, name)
        if skip is None:
            lk.send(now, "param_value", *args)
        else:
            for a in targets:
                if a != skip:
                    lk.send(now, "param_value", *args, addr=a)
        return True

    def _list_one(self, now: float, lk: GcsLink) -> bool:
        """The next value of the oldest list transfer of `lk`; False when none is due or over budget."""
        lists = lk.param_out.lists
        if not lists or not lk.budget.available(now, PARAM_VALUE_BYTES):
            return False
        addr, i = next(iter(lists.items()))
        if i + 1 >= len(PARAMS):
            del lists[addr]
        else:
            lists[addr] = i + 1
        if not lk.trusts(addr, now):  # the requester has gone: forget its list
            lists.pop(addr, None)
            return True
        if i == HASH_POSITION:
            lk.send(now, "param_value_uint32", *self.hash_args(lk), addr=addr)
        else:
            lk.send(now, "param_value", *self._value_args(lk, PARAMS[i].name), addr=addr)
        return True

    # -- storage ---------------------------------------------------------------------------------------

    def changed(self) -> dict[str, float]:
        """{name: value} of the parameters that differ from the defaults (a stream's own rate on a link,
        set by MAV_CMD_SET_MESSAGE_INTERVAL, is link state, not a parameter: as in PX4, it does not
        outlive the daemon)."""
        return {p.name: get_param(self.live, p.name) for p in PARAMS
                if get_param(self.live, p.name) != get_param(self.defaults, p.name)}

    def persist(self) -> None:
        """Have the changed values written (paced: `PacedStore`; nothing when storage is off)."""
        if self.store is not None:
            self.store.save_soon(self.changed)

    def _with_stored(self, values: dict[str, float], where: str) -> LiveSettings:
        live = self.defaults
        for name, value in values.items():
            try:
                live = set_param(live, name, value)
            except ParamError as exc:
                raise ParamStoreError(f"parameter file {where}: {exc}") from exc
        return replace(live, version=self.live.version + 1)

    def load_stored(self) -> int:
        """At start: the defaults with the stored values applied; how many came from the file."""
        if self.store is None:
            return 0
        values = self.store.load()
        self.live = self._with_stored(values, str(self.store.path))
        return len(values)

    def _announce(self, before: LiveSettings) -> None:
        for p in PARAMS:
            if get_param(before, p.name) != get_param(self.live, p.name):
                self.links.announce(p.name)

    def storage_command(self, now: float, action: float) -> Result:
        """MAV_CMD_PREFLIGHT_STORAGE param1: 0 reload from storage, 1 write, 2 / 4 reset to the defaults."""
        before = self.live
        if action in (2.0, 4.0):
            self.live = replace(self.defaults, version=self.live.version + 1)
            self._announce(before)
            self.persist()
            self.gate.emit(self.events, now, "storage", "reset", "Parameters reset to defaults", Severity.INFO)
            return Result.ACCEPTED
        if action not in (0.0, 1.0):
            return Result.UNSUPPORTED
        if self.store is None:
            self.gate.emit(self.events, now, "storage", "off", "Parameter storage is off")
            return Result.DENIED
        if action == 1.0:
            self.persist()
            return Result.ACCEPTED
        try:
            self.live = self._with_stored(self.store.load(), str(self.store.path))
        except ParamStoreError as exc:
            if self.gate.emit(self.events, now, "storage", "failed", f"Parameter reload failed: {exc}"[:50],
                              Severity.ERROR):
                self.log(str(exc))
            return Result.FAILED
        self._announce(before)
        self.gate.emit(self.events, now, "storage", "reloaded", "Parameters reloaded from storage", Severity.INFO)
        return Result.ACCEPTED
