"""The demo's ULog read by a second reader we did not write: Foxglove's `@foxglove/ulog` (npm, the reader of
Foxglove's ULog support), run with node, against pyulog's reading of the same file field for field.

The reader is installed from the npm registry into a temporary directory (pinned); the test is skipped, with
the reason, only where node or npm are missing.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pyulog = pytest.importorskip("pyulog")
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(shutil.which("node") is None or shutil.which("npm") is None,
                                 reason="node and npm are needed to run @foxglove/ulog")]

READER = "@foxglove/ulog@2.3.2"

DUMP_JS = r"""
const { ULog, MessageType } = require("@foxglove/ulog");
const { FileReader } = require("@foxglove/ulog/node");
async function main() {
  const ulog = new ULog(new FileReader(process.argv[2]));
  await ulog.open();
  const topics = {};
  for await (const msg of ulog.readMessages()) {
    if (msg.type === MessageType.Data) {
      const name = ulog.subscriptions.get(msg.msgId)?.name ?? `?${msg.msgId}`;
      (topics[name] ??= []).push(msg.value);
    }
  }
  const params = Object.fromEntries([...ulog.header.parameters].map(([k, v]) => [k, v.value]));
  const text = JSON.stringify({ params, topics },
    (k, v) => (typeof v === "bigint" ? Number(v) : ArrayBuffer.isView(v) ? Array.from(v) : v));
  require("fs").writeFileSync(process.argv[3], text);
}
main().catch((e) => { console.error(e); process.exit(1); });
"""


@pytest.fixture(scope="module")
def reader(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("foxglove-ulog")
    (d / "package.json").write_text('{"name": "attctl-ulog-check", "private": true}\n')
    proc = subprocess.run(["npm", "install", "--no-audit", "--no-fund", "--silent", READER], cwd=d,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (d / "dump.js").write_text(DUMP_JS)
    return d


def test_foxglove_reads_the_demo_log_as_pyulog_does(tmp_path: Path, reader: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "attctl", "demo", "--duration", "2", "--no-plots", "--airframe",
                           "hexa_x", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    path = out / "flight_nftbsc.ulg"
    dump = tmp_path / "dump.json"
    node = subprocess.run(["node", "dump.js", str(path), str(dump)], cwd=reader, capture_output=True, text=True,
                          timeout=120)
    assert node.returncode == 0, node.stderr[-2000:]
    fox = json.loads(dump.read_text())
    log = pyulog.ULog(str(path))
    assert fox["params"] == pytest.approx(log.initial_parameters, rel=0, abs=0)
    ours = {d.name: d for d in log.data_list}
    assert set(fox["topics"]) == set(ours) >= {"vehicle_attitude", "actuator_outputs", "attctl_state", "attctl_law"}
    for name, rows in fox["topics"].items():
        data = ours[name].data
        assert len(rows) == len(data["timestamp"]), name
        for field in rows[0]:
            got = np.array([r[field] for r in rows], dtype=float)
            if got.ndim == 2:  # arrays: pyulog names them field[i]
                want = np.stack([data[f"{field}[{i}]"] for i in range(got.shape[1])], axis=1).astype(float)
            else:
                want = np.asarray(data[field], dtype=float)
            np.testing.assert_array_equal(got, want, err_msg=f"{name}.{field}")
    assert len(fox["topics"]["actuator_outputs"][0]["output"]) == 6  # one per rotor of the hexa
