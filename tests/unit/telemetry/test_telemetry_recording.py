"""The pure parts of `attctl telemetry --mcap/--foxglove`: schemas, publish time, the layout, the recorder on
a file (no zenoh), the bounded inbox, and the command's usage errors (exit 2, naming the extra to install)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from attctl.telemetry.schemas import KINDS, infer, kind_of, schema_for
from attctl.telemetry.tool import cli
from attctl.telemetry.tool.layout import PANELS, evaluate, foxglove_layout, full_path, layout_json, parse_path
from attctl.telemetry.tool.recording import McapRecorder, publish_time_ns, read_mcap
from attctl.telemetry.tool.sinks import Inbox, decode

ROOT = Path(__file__).resolve().parents[3]
STATE = {"t": 1.25, "seq": 7, "law": "nftbsc", "armed": True, "mode": "TRAJECTORY", "attitude": [0.1, 0.2, 0.3],
         "rates": [0.0, None, 0.0], "ref": [0.0, 0.0, 0.0], "ref_rate": [0.0, 0.0, 0.0], "z1": [0.1, 0.2, 0.3],
         "z2": [0.0, 0.0, 0.0], "torque": [0.01, 0.0, 0.0], "torque_applied": [0.01, 0.0, 0.0], "thrust": 7.36,
         "rotor_speed": [200.0, 201.0, 202.0, 203.0], "saturated": False}


def foxglove_readable(schema: dict, where: str = "") -> None:
    """What Foxglove's JSON Schema reader accepts: objects with properties, one string type per field,
    arrays with a typed item (it raises on type unions, "null", untyped fields)."""
    assert schema.get("type") == "object" and isinstance(schema.get("properties"), dict), where
    for name, prop in schema["properties"].items():
        t = prop.get("type")
        assert t in ("boolean", "string", "number", "integer", "object", "array"), (where, name, t)
        if t == "object":
            foxglove_readable(prop, f"{where}.{name}")
        if t == "array":
            item = prop["items"]
            assert item.get("type") in ("boolean", "string", "number", "integer", "object"), (where, name)
            if item["type"] == "object":
                foxglove_readable(item, f"{where}.{name}[]")


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_schemas_are_foxglove_readable_with_units_and_open(kind: str) -> None:
    name, schema = schema_for(f"attctl/1/{kind}")
    assert name == schema["title"] and name.startswith("attctl.")
    foxglove_readable(schema, kind)
    assert schema["additionalProperties"] is True
    assert set(schema["required"]) <= set(schema["properties"])
    json.dumps(schema, allow_nan=False)


def test_state_schema_units_and_fields() -> None:
    props = schema_for("attctl/2/state")[1]["properties"]
    assert set(STATE) <= set(props)
    units = {"t": "[s]", "attitude": "[rad]", "rates": "[rad/s]", "ref": "[rad]", "ref_rate": "[rad/s]",
             "z1": "[rad]", "z2": "[rad/s]", "torque": "[N·m]", "torque_applied": "[N·m]", "thrust": "[N]",
             "rotor_speed": "[rad/s]"}
    for field, unit in units.items():
        assert unit in props[field]["description"], field
    assert props["attitude"]["minItems"] == props["attitude"]["maxItems"] == 3
    assert (props["rotor_speed"]["minItems"], props["rotor_speed"]["maxItems"]) == (1, 8)  # one per rotor
    assert "lyapunov" in props  # optional; anything else is allowed too


def test_unknown_keys_get_a_schema_inferred_from_their_first_sample() -> None:
    name, schema = schema_for("sitl/1/truth", {"t": 0.5, "q": [1.0, 0.0, 0.0, 0.0], "ok": True, "n": {"a": "x"}})
    assert name == "attctl.inferred.truth"
    foxglove_readable(schema)
    assert schema["properties"]["q"] == {"type": "array", "items": {"type": "number"}}
    assert infer(None) == {"type": "number"} and kind_of("a/b/c") == "c"


def test_publish_time_is_the_samples_own_time() -> None:
    assert publish_time_ns("state", {"t": 1.25}, 99) == 1_250_000_000
    assert publish_time_ns("state", {"t": 0.001}, 99) == 1_000_000
    assert publish_time_ns("events", {"wall_time": 1.7e9}, 99) == 1_700_000_000 * 10**9
    for bad in (None, float("nan"), -1.0, True, "1", 1e300):
        assert publish_time_ns("state", {"t": bad}, 99) == 99
    assert publish_time_ns("loop", {"t": 3.0}, 99) == 99  # no time of its own: the log time


def test_decode_keeps_objects_and_wraps_the_rest() -> None:
    raw = b'{"a":1}'
    assert decode(raw) == ({"a": 1}, raw)
    assert decode(b"[1,2]") == ({"value": [1, 2]}, b'{"value":[1,2]}')
    assert decode(b'{"a":NaN,"b":[Infinity]}') == ({"a": None, "b": [None]}, b'{"a":null,"b":[null]}')
    assert decode(b"-Infinity") == ({"value": None}, b'{"value":null}')
    payload, data = decode(b"\xffnot json")
    assert "text" in payload and json.loads(data) == payload


def test_inbox_never_blocks_and_counts_drops() -> None:
    box = Inbox(maxsize=3)
    for i in range(5):
        box.offer(i, "k", b"{}")
    assert (box.offered, box.dropped) == (5, 2)
    assert [box.get(0)[0] for _ in range(3)] == [0, 1, 2] and box.get(0) is None


# ---------------------------------------------------------------------------------------------- layout


def test_layout_file_is_the_generated_one() -> None:
    assert (ROOT / "docs" / "foxglove-layout.json").read_text() == layout_json("attctl/1")


def test_layout_panels_plot_paths_that_exist_in_the_schemas() -> None:
    lay = foxglove_layout("attctl/1")
    leaves: list[str] = []

    def walk(node):
        if isinstance(node, str):
            leaves.append(node)
        else:
            assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
            walk(node["first"])
            walk(node["second"])

    walk(lay["layout"])
    assert sorted(leaves) == sorted(lay["configById"]) and len(leaves) == len(PANELS)
    wanted = {"attctl/1/state.attitude[0]", "attctl/1/state.ref[0]", "attctl/1/state.z1[0]",
              "attctl/1/state.torque[0]", "attctl/1/state.torque_applied[0]", "attctl/1/state.rotor_speed[3]",
              "attctl/1/loop.lateness_us.p99"}
    paths = {p["value"] for cfg in lay["configById"].values() for p in cfg.get("paths", [])}
    assert wanted <= paths
    for path in paths:
        topic, parts = parse_path(path)
        node = schema_for(topic)[1]
        for part in parts:  # walk the schema along the path
            if isinstance(part, int):
                assert node["type"] == "array" and part < node.get("maxItems", part + 1), path
                node = node["items"]
            else:
                node = node["properties"][part]
        assert node["type"] == "number", path
    raw = lay["configById"]["RawMessages!status"]
    assert raw["topicPath"] == "attctl/1/status"


def test_message_paths_evaluate_on_samples() -> None:
    topic, parts = parse_path(full_path("attctl/1", "state.attitude[2]"))
    assert (topic, parts) == ("attctl/1/state", ["attitude", 2])
    assert evaluate(STATE, parts) == 0.3
    assert evaluate(STATE, ["attitude", 5]) is None and evaluate(STATE, ["nope"]) is None
    assert evaluate({"lateness_us": {"p99": 4.0}}, parse_path("x.lateness_us.p99")[1]) == 4.0
    with pytest.raises(ValueError):
        parse_path("attctl/1/state.a[0:2]")


# ---------------------------------------------------------------------------------------------- recorder


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_recorder_round_trip_chunks_by_time_and_refuses_an_existing_file(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    path = tmp_path / "r.mcap"
    clock = FakeClock()
    rec = McapRecorder(path, flush_s=1.0, clock=clock)
    assert not path.exists()  # the constructor does no I/O
    rec.open()
    for k in range(30):
        clock.now = k * 0.1  # 3 s: chunks closed at 1 s and 2 s, the last one by close()
        p = dict(STATE, t=k * 0.01, seq=k)
        rec.write("attctl/1/state", p, json.dumps(p).encode(), 1_000_000_000 + k)
        rec.tick()
    rec.write("attctl/1/events", {"text": "x", "wall_time": 2.0}, b'{"text":"x","wall_time":2.0}', 5)
    rec.close()
    rec.close()  # idempotent
    assert rec.chunks_flushed == 2
    with open(path, "rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        assert s.statistics.message_count == 31 and s.statistics.chunk_count == 3
        assert sorted(ch.topic for ch in s.channels.values()) == ["attctl/1/events", "attctl/1/state"]
        msgs = [(ch.topic, m) for _s, ch, m in reader.iter_messages(log_time_order=False)]
    states = [m for t, m in msgs if t.endswith("state")]
    assert [m.sequence for m in states] == list(range(30))
    assert [m.publish_time for m in states] == [round(k * 0.01 * 1e9) for k in range(30)]
    ev = next(m for t, m in msgs if t.endswith("events"))
    assert (ev.log_time, ev.publish_time, ev.sequence) == (5, 2_000_000_000, 0)
    assert len(list(read_mcap(path))) == 31
    with pytest.raises(FileExistsError):
        McapRecorder(path).open()


# ----------------------------------------------------------------------------------------------- command


def test_usage_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    existing = tmp_path / "x.mcap"
    existing.write_bytes(b"")
    cases = [
        (["--mcap", str(tmp_path / "a.mcap"), "--json"], "cannot be combined"),
        (["--foxglove", "--rate"], "cannot be combined"),
        (["--mcap", str(existing)], "already exists"),
        (["--mcap", str(tmp_path / "no" / "a.mcap")], "does not exist"),
        (["--foxglove", "--foxglove-port", "70000"], "not a port"),
    ]
    for argv, needle in cases:
        assert cli.main(argv) == 2, argv
        assert needle in capsys.readouterr().err, argv


@pytest.mark.parametrize("module,sub,flag,extra", [
    ("websockets", "websockets.sync.server", "--foxglove", "attctl[foxglove]"),
    ("mcap", "mcap.writer", "--mcap", "attctl[mcap]")])
def test_missing_extra_names_it_and_exits_2(tmp_path: Path, module: str, sub: str, flag: str, extra: str) -> None:
    """Without the extra's package (the Foxglove bridge serves on `websockets`; MCAP needs `mcap`): exit 2 and
    the install command, no traceback."""
    args = [flag] + ([str(tmp_path / "a.mcap")] if flag == "--mcap" else [])
    code = (f"import sys; sys.modules[{module!r}] = None; sys.modules[{sub!r}] = None\n"
            f"from attctl.telemetry.tool import cli; sys.exit(cli.main({args!r}))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 2, done.stderr
    assert f"pip install '{extra}'" in done.stderr and "Traceback" not in done.stderr
