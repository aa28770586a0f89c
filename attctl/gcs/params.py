"""The MAVLink parameter protocol (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET → PARAM_VALUE).

PX4's `mavlink_parameters.cpp` counterpart. `ParamService` holds the live settings
(`attctl.params.table.LiveSettings`, replaced — never mutated — on every accepted write, its
`version` bumped so the controller picks the change up on the next tick). Every value
is MAV_PARAM_TYPE_REAL32. A refused write is answered with the unchanged value and a
STATUSTEXT saying why (rate-limited per parameter so that a flood says it once per 0.2 s).
Every PARAM_VALUE (list, read, set — accepted or not) is broadcast, as the parameter protocol
says, so that every ground station's copy stays current: to every peer of both GCS links
and the requester. With signing on, only signed requests are answered at all.

Storage (attctl.params.store): every accepted write is persisted — the values that differ
from the defaults (the configuration's) — and MAV_CMD_PREFLIGHT_STORAGE reloads (param1 = 0),
saves (1) or resets to the defaults (2, and 4 "reset all"), as PX4's commander does; every
parameter whose value changed is announced with PARAM_VALUE to all ground stations.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import replace

from attctl.config.sections import STREAMS
from attctl.control.events import EventSink, Result, Severity
from attctl.gcs.links import GcsLinks, Peer
from attctl.mavlink import codec as mio
from attctl.params.store import ParamStore, ParamStoreError
from attctl.params.table import PARAM_INDEX, PARAMS, LiveSettings, ParamError, all_params, get_param, set_param

MAV = mio.MAV
STREAM_PARAM = {sp.name: sp.param for sp in STREAMS}
_PARAM_STREAM = {sp.param: sp.name for sp in STREAMS}


def param_name(raw: bytes | str) -> str:
    """A param_id field (bytes or str, NUL-padded to 16) → the name."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()


class ParamService:
    """Answers the parameter protocol on the GCS links; `live` is the current LiveSettings."""

    def __init__(self, live: LiveSettings, links: GcsLinks, events: EventSink,
                 log: Callable[[str], None], control_time: Callable[[], float],
                 store: ParamStore | None = None) -> None:
        self.defaults = live
        self._param_streams = dict(live.streams)  # the stream rates as parameters set them
        self.live = live
        self.store = store
        self.links = links
        self.events = events
        self.log = log
        self.control_time = control_time
        self.counters: Counter[str] = Counter()

    def _value_args(self, name: str) -> tuple:
        return (name.encode(), get_param(self.live, name), MAV.MAV_PARAM_TYPE_REAL32, len(PARAMS),
                PARAM_INDEX[name])

    def _broadcast(self, now: float, peer: Peer | None, args: tuple) -> None:
        self.links.broadcast(now, "param_value", *args)
        if peer is not None and not peer.link.is_target(now, peer.addr):
            peer.reply(now, "param_value", *args)

    def send_value(self, now: float, peer: Peer | None, name: str) -> None:
        """PARAM_VALUE of `name` to every GCS peer and the requester (`peer`, None for a change of our own)."""
        self._broadcast(now, peer, self._value_args(name))

    def on_request_list(self, now: float, peer: Peer) -> None:
        for i, (name, value) in enumerate(all_params(self.live)):
            self._broadcast(now, peer, (name.encode(), value, MAV.MAV_PARAM_TYPE_REAL32, len(PARAMS), i))

    def on_request_read(self, now: float, peer: Peer, param_id: bytes | str, param_index: int) -> None:
        name = param_name(param_id)
        if param_index >= 0:
            name = PARAMS[param_index].name if param_index < len(PARAMS) else ""
        if name in PARAM_INDEX:
            self.send_value(now, peer, name)
        else:
            self.counters["param_unknown"] += 1
            self.events.emit(now, f"Unknown parameter {name[:20]!r}", Severity.WARNING, key="pu", min_interval=0.5)

    def on_set(self, now: float, peer: Peer, param_id: bytes | str, value: float) -> None:
        name = param_name(param_id)
        try:
            self.live = set_param(self.live, name, float(value))
            stream = _PARAM_STREAM.get(name)
            if stream is not None:  # a rate set as a parameter is kept as one (and persisted)
                self._param_streams = {**self._param_streams, stream: self.live.streams[stream]}
        except ParamError as exc:
            self.counters["param_refused"] += 1
            key = f"param:{name}" if name in PARAM_INDEX else "param:unknown"  # a flood says it once per 0.2 s
            self.events.emit(now, str(exc), Severity.WARNING, key=key, min_interval=0.2)
            if name in PARAM_INDEX:
                self.send_value(now, peer, name)
            return
        self.events.emit(now, f"{name} = {get_param(self.live, name):g}")
        self.log(f"parameter {name} set at t={self.control_time():.4f} s, applied from the next tick")
        self.send_value(now, peer, name)
        self.persist()

    # -- storage ---------------------------------------------------------------------------------------

    def changed(self) -> dict[str, float]:
        """{name: value} of the parameters that differ from the defaults. A stream rate changed by
        MAV_CMD_SET_MESSAGE_INTERVAL counts with the value parameters gave it (as in PX4, a command's
        rate does not outlive the daemon)."""
        view = replace(self.live, streams=self._param_streams)
        out = {}
        for p in PARAMS:
            v = get_param(view, p.name)
            if v != get_param(self.defaults, p.name):
                out[p.name] = v
        return out

    def persist(self) -> None:
        """Hand the changed values to the store's writer thread (nothing when storage is off)."""
        if self.store is not None:
            self.store.save_async(self.changed())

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
        self._param_streams = dict(self.live.streams)
        return len(values)

    def _announce(self, now: float, before: LiveSettings) -> None:
        for p in PARAMS:
            if get_param(before, p.name) != get_param(self.live, p.name):
                self.links.broadcast(now, "param_value", *self._value_args(p.name))

    def storage_command(self, now: float, action: float) -> Result:
        """MAV_CMD_PREFLIGHT_STORAGE param1: 0 reload from storage, 1 write, 2 / 4 reset to the defaults."""
        before = self.live
        if action in (2.0, 4.0):
            self.live = replace(self.defaults, version=self.live.version + 1)
            self._param_streams = dict(self.live.streams)
            self._announce(now, before)
            self.persist()
            self.events.emit(now, "Parameters reset to defaults")
            return Result.ACCEPTED
        if action not in (0.0, 1.0):
            return Result.UNSUPPORTED
        if self.store is None:
            self.events.emit(now, "Parameter storage is off", Severity.WARNING)
            return Result.DENIED
        if action == 1.0:
            self.persist()
            return Result.ACCEPTED
        try:
            self.live = self._with_stored(self.store.load(), str(self.store.path))
            self._param_streams = dict(self.live.streams)
        except ParamStoreError as exc:
            self.events.emit(now, f"Parameter reload failed: {exc}"[:50], Severity.ERROR)
            self.log(str(exc))
            return Result.FAILED
        self._announce(now, before)
        self.events.emit(now, "Parameters reloaded from storage")
        return Result.ACCEPTED

    def set_stream_rate(self, now: float, stream: str, hz: float) -> None:
        """A stream's rate changed by MAV_CMD_SET_MESSAGE_INTERVAL: its ATC_SR_* parameter takes the value
        (one rate for both links) and its PARAM_VALUE is broadcast. Not a parameter write for the
        controller: the law is not rebuilt."""
        streams = dict(self.live.streams)
        streams[stream] = hz
        self.live = replace(self.live, streams=streams)
        self.send_value(now, None, STREAM_PARAM[stream])
