"""Message contents a ground station reads (findings 14, 15, 17, 18): SYS_STATUS, STATUSTEXT chunks, FTP,
AUTOPILOT_VERSION, ATTITUDE_QUATERNION — the builders alone, no sockets."""

from __future__ import annotations

from attctl.core.laws import Reference
from attctl.gcs import ftp, metadata, services
from attctl.gcs.streams import Snapshot, build
from attctl.mavlink import codec as mio

MAV = mio.MAV
PREARM = MAV.MAV_SYS_STATUS_PREARM_CHECK


def _snap(**kw) -> Snapshot:
    base = dict(uptime_s=1.5, heartbeat=(2, 12, 129, 0, 4), angles=(0.1, -0.2, 0.3), rates=(0.01, 0.02, 0.03),
                ref=Reference((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), thrust_norm=0.4,
                controls=(0.5, 0.5, 0.5, 0.5), torque_cmd=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0), healthy=True,
                prearm_ok=True, load_permille=10, errors=0)
    base.update(kw)
    return Snapshot(**base)


def test_sys_status_battery_not_measured_and_prearm_bit() -> None:
    (name, args), = build("sys_status", _snap())
    assert name == "sys_status"
    assert args[4] == 0xFFFF and args[5] == -1 and args[6] == -1  # voltage, current, remaining: unknown
    assert args[2] & PREARM
    (_, args), = build("sys_status", _snap(healthy=False, prearm_ok=True))  # armed in a failsafe
    assert args[2] & PREARM and not args[2] & MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO
    (_, args), = build("sys_status", _snap(prearm_ok=False))
    assert not args[2] & PREARM


def test_attitude_quaternion_stream() -> None:
    (name, args), = build("attitude_quaternion", _snap())
    codec = mio.MavCodec(1, 1)
    m, = mio.MavCodec(255, 190).decode(codec.encode(name, *args))
    assert m.get_type() == "ATTITUDE_QUATERNION" and m.time_boot_ms == 1500
    q = (m.q1, m.q2, m.q3, m.q4)
    assert abs(sum(v * v for v in q) - 1.0) < 1e-6 and q[0] > 0.9
    assert abs(m.rollspeed - 0.01) < 1e-6


def test_statustext_chunks_long_text_without_cutting_a_character() -> None:
    assert services.statustext_chunks("Armed (command)", 4) == [(b"Armed (command)", 0, 0)]
    text = "Température hors plage: ATC_K1 réglé à 1000 (limite) — refusé pour sécurité, voir le journal"
    chunks = services.statustext_chunks(text, 7)
    assert len(chunks) >= 2 and all(cid == 7 for _, cid, _ in chunks)
    assert [seq for _, _, seq in chunks] == list(range(len(chunks)))
    assert all(len(c) <= 50 for c, _, _ in chunks) and len(chunks[-1][0]) < 50
    assert "".join(c.decode("utf-8") for c, _, _ in chunks) == text  # every chunk is whole UTF-8
    exact = services.statustext_chunks("x" * 100, 9)
    assert [len(c) for c, _, _ in exact] == [50, 50, 0]  # the empty chunk ends it
    codec = mio.MavCodec(1, 1)
    decoded = [mio.MavCodec(255, 190).decode(codec.encode("statustext", 6, c, cid, seq))[0] for c, cid, seq in chunks]
    assert [(d.id, d.chunk_seq) for d in decoded] == [(7, i) for i in range(len(chunks))]


class _Peer:
    system, component = 255, 190

    def __init__(self) -> None:
        self.sent: list[tuple] = []

    def reply(self, now: float, name: str, *args) -> None:
        self.sent.append((name, *args))


def test_ftp_target_checks_none_ack_and_responses_never_answered() -> None:
    p = _Peer()
    server = ftp.FtpServer(metadata.served().files)
    req = bytes([5, 0, 2, 7] + [0] * 247)  # seq 5, session 2, opcode 7 (WriteFile): read-only, refused
    assert services.on_ftp(0.0, p, 1, 1, req, 1, 1, server)
    assert p.sent[-1][4][3] == services.FTP_NAK and p.sent[-1][4][0] == 6 and p.sent[-1][4][5] == 7
    assert p.sent[-1][4][12] == ftp.ERR_FILE_PROTECTED
    assert not services.on_ftp(0.0, p, 2, 1, req, 1, 1, server) and len(p.sent) == 1  # another system: ignored
    assert not services.on_ftp(0.0, p, 1, 9, req, 1, 1, server) and len(p.sent) == 1  # another component
    services.on_ftp(0.0, p, 0, 0, bytes([8, 0, 0, 0] + [0] * 247), 1, 1, server)  # opcode 0 (None): ACK
    assert p.sent[-1][4][3] == services.FTP_ACK and p.sent[-1][4][4] == 0
    n = len(p.sent)
    for op in (128, 129):  # an ACK or NAK from the other side is a response: no answer
        services.on_ftp(0.0, p, 1, 1, bytes([1, 0, 0, op] + [0] * 247), 1, 1, server)
    assert len(p.sent) == n


def test_autopilot_version_advertises_c_cast_parameter_encoding() -> None:
    p = _Peer()
    services.send_autopilot_version(0.0, p, 1)
    caps = p.sent[0][1]
    assert caps & MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST and caps & MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert caps & MAV.MAV_PROTOCOL_CAPABILITY_FTP  # the read-only component-metadata server (attctl.gcs.ftp)
