"""The wheel, installed into a fresh environment and run from another directory: the shipped configs are
package data found through importlib.resources, not files next to the source tree (issue 17).

Offline and hermetic: the wheel is built from a copy of what the Docker build context holds (pyproject.toml,
README.md, attctl/ with its configs link, sitl/, configs/; no build/ or *.egg-info left by earlier builds),
without build isolation (the test extra's setuptools) and installed with
--no-deps into a new venv; its dependencies come from the development environment's site-packages, added
to the new venv's path by a .pth file. That directory's own .pth files (the editable install's finder)
are not processed, so `attctl` and `sitl` are imported from the wheel only, as the test checks.
(The image's build installs the wheel's dependencies from the lock: `make docker-check`.)
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow

CHECK = """
import json, pathlib, sys
import attctl, sitl
from attctl.config.schema import load_config, packaged_config, packaged_configs
from attctl.config.sections import AttctlConfig
from sitl.config import SitlConfig
from sitl.montecarlo.config import DEFAULT_CONFIG, MonteCarloConfig
assert load_config(AttctlConfig, packaged_config("default.yaml")) == AttctlConfig()
assert load_config(SitlConfig, packaged_config("sitl.yaml")) == SitlConfig()
assert load_config(MonteCarloConfig, DEFAULT_CONFIG) == MonteCarloConfig()
print(json.dumps({"attctl": attctl.__file__, "sitl": sitl.__file__, "configs": str(packaged_configs()),
                  "default_config": str(DEFAULT_CONFIG), "yaml": sorted(p.name for p in packaged_configs().iterdir())}))
"""


def _run(argv: list[str], cwd: Path, timeout: float = 300.0) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["MPLBACKEND"] = "Agg"
    r = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{argv} exited {r.returncode}:\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with attctl installed from its wheel (and nothing of the source tree)."""
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    junk = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in ("attctl", "sitl", "configs"):
        shutil.copytree(ROOT / name, src / name, symlinks=True, ignore=junk)
    assert (src / "attctl" / "configs").is_symlink()
    dist = base / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "--quiet",
          "-w", str(dist), str(src)], cwd=base)
    (wheel,) = dist.glob("attctl-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for yaml_file in (ROOT / "configs").glob("*.yaml"):
        assert f"attctl/configs/{yaml_file.name}" in names, f"{yaml_file.name} is not in the wheel"
    assert not any(n.startswith(("tests/", "configs/", "bench/", "docs/")) for n in names)

    env = base / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(env)], cwd=base)
    _run([sys.executable, "-m", "pip", "--python", str(env / "bin" / "python"), "install", "--quiet", "--no-deps",
          "--no-index", str(wheel)], cwd=base)
    purelib = Path(_run([str(env / "bin" / "python"), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                        cwd=base).stdout.strip())
    (purelib / "_dev_dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    return env


def test_the_installed_wheel_finds_its_configs_as_package_data(venv: Path, tmp_path: Path) -> None:
    r = _run([str(venv / "bin" / "python"), "-c", CHECK], cwd=tmp_path)
    found = json.loads(r.stdout.strip().splitlines()[-1])
    for key in ("attctl", "sitl", "configs", "default_config"):
        assert Path(found[key]).is_relative_to(venv), (key, found[key])
        assert not Path(found[key]).resolve().is_relative_to(ROOT), (key, found[key])
    assert Path(found["configs"]).is_dir() and not Path(found["configs"]).is_symlink()
    assert found["yaml"] == sorted(p.name for p in (ROOT / "configs").glob("*.yaml"))
    for name in found["yaml"]:  # the same bytes as the repository's files
        assert (Path(found["configs"]) / name).read_bytes() == (ROOT / "configs" / name).read_bytes()


def test_paper_and_montecarlo_run_from_another_directory(venv: Path, tmp_path: Path) -> None:
    attctl = str(venv / "bin" / "attctl")
    _run([attctl, "paper", "--duration", "1", "--no-plots"], cwd=tmp_path)
    metrics = json.loads((tmp_path / "paper-out" / "metrics.json").read_text())
    assert metrics
    r = _run([attctl, "montecarlo", "--runs", "4", "--no-plots"], cwd=tmp_path)
    assert (tmp_path / "montecarlo-out" / "summary.json").is_file(), r.stdout + r.stderr
    r = _run([attctl, "montecarlo", "--help"], cwd=tmp_path)
    assert "montecarlo.yaml" in r.stdout
