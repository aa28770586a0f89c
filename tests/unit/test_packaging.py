"""Packaging: the shipped configs (package data found through importlib.resources, one copy of each file in
the repository) and the Docker image's lock (requirements/image.txt) against pyproject.toml's ranges.

The wheel itself, installed into a fresh environment, is tests/integration/test_wheel.py's."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import tomllib
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

import attctl
from attctl.config.schema import load_config, packaged_config, packaged_configs, read_yaml
from attctl.config.sections import AttctlConfig
from sitl.config import SitlConfig
from sitl.montecarlo.config import DEFAULT_CONFIG, MonteCarloConfig

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
LOCK = ROOT / "requirements" / "image.txt"
#: the extras the image installs (Makefile `lock`: --extra plot --extra mcap)
IMAGE_EXTRAS = ("plot", "mcap")


# ---------------------------------------------------------------------------- shipped configs


def test_the_package_configs_are_the_repositorys_configs_directory() -> None:
    # one source of truth: attctl/configs is a symlink to configs/, not a second copy
    link = Path(attctl.__file__).parent / "configs"
    assert link.is_symlink() and link.readlink() == Path("..") / "configs"
    assert link.resolve() == (ROOT / "configs").resolve()
    assert Path(str(packaged_configs())).resolve() == (ROOT / "configs").resolve()


def test_every_yaml_in_configs_is_package_data() -> None:
    globs = PYPROJECT["tool"]["setuptools"]["package-data"]["attctl"]
    assert globs[0] == "configs/*.yaml"
    # the vendored MAVLink component-metadata schemas (attctl/gcs/schemas) ship too
    vendored = {p.relative_to(ROOT / "attctl").as_posix() for p in (ROOT / "attctl" / "gcs" / "schemas").iterdir()}
    assert vendored == {f for g in globs[1:] for f in vendored if Path(f).match(g)}
    assert {"gcs/schemas/general.schema.json", "gcs/schemas/parameter.schema.json"} <= vendored
    shipped = sorted(p.name for p in packaged_configs().iterdir() if p.name.endswith(".yaml"))
    assert shipped == sorted(p.name for p in (ROOT / "configs").glob("*.yaml"))
    assert {"default.yaml", "sitl.yaml", "montecarlo.yaml", "demo.yaml"} <= set(shipped)


@pytest.mark.parametrize(("name", "cls"), [("default.yaml", AttctlConfig), ("sitl.yaml", SitlConfig),
                                           ("montecarlo.yaml", MonteCarloConfig)])
def test_the_packaged_defaults_load_through_importlib_resources(name: str, cls: type) -> None:
    res = packaged_config(name)
    assert res.is_file()
    assert load_config(cls, res) == cls()
    assert read_yaml(res) == read_yaml(ROOT / "configs" / name)


def test_montecarlo_default_config_is_the_packaged_file() -> None:
    assert DEFAULT_CONFIG.is_file() and DEFAULT_CONFIG.name == "montecarlo.yaml"
    assert Path(str(DEFAULT_CONFIG)).resolve() == (ROOT / "configs" / "montecarlo.yaml").resolve()


def test_no_code_finds_configs_relative_to_its_source_file() -> None:
    # the trap of issue 17: Path(__file__).parents[n] / "configs" points into site-packages once installed
    bad = re.compile(r"""(__file__|parents\[|\.parent\b).*["']configs["']|["']configs["'].*__file__""")
    hits = [f"{p.relative_to(ROOT)}:{i}" for pkg in ("attctl", "sitl") for p in (ROOT / pkg).rglob("*.py")
            for i, line in enumerate(p.read_text().splitlines(), 1) if bad.search(line)]
    assert hits == []


# ---------------------------------------------------------------------------- the image's lock


def _lock_pins() -> dict[str, tuple[str, list[str]]]:
    """name -> (version, hashes) of requirements/image.txt."""
    text = re.sub(r"\\\n", " ", LOCK.read_text())
    pins: dict[str, tuple[str, list[str]]] = {}
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9_.\-]+)==([^\s;]+)((?:\s+--hash=sha256:[0-9a-f]{64})+)", line)
        assert m, f"not an exact, hashed pin: {line[:80]}"
        pins[canonicalize_name(m[1])] = (m[2], re.findall(r"sha256:([0-9a-f]{64})", m[3]))
    return pins


def _image_requirements() -> list[Requirement]:
    project = PYPROJECT["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in IMAGE_EXTRAS:
        reqs += [Requirement(r) for r in project["optional-dependencies"][extra]]
    for line in (ROOT / "requirements" / "image.in").read_text().splitlines():
        if line.split("#", 1)[0].strip():
            reqs.append(Requirement(line.split("#", 1)[0].strip()))
    return reqs


def test_the_lock_pins_every_image_requirement_within_pyprojects_ranges() -> None:
    pins = _lock_pins()
    assert len(pins) >= 10
    for req in _image_requirements():
        name = canonicalize_name(req.name)
        assert name in pins, f"{req} is not in {LOCK.name}: run `make lock`"
        assert req.specifier.contains(pins[name][0], prereleases=True), \
            f"{LOCK.name} pins {name}=={pins[name][0]}, outside {req}: run `make lock`"
        assert pins[name][1], name


def test_the_lock_is_generated_by_make_lock_with_the_image_extras() -> None:
    assert LOCK.read_text().startswith("# This file was autogenerated by uv via the following command:\n"
                                       "#    make lock\n")
    make = (ROOT / "Makefile").read_text()
    flags = make.split("LOCK_FLAGS :=", 1)[1].split("\nlock:", 1)[0]
    assert re.findall(r"--extra (\w+)", flags) == list(IMAGE_EXTRAS)
    assert "--generate-hashes" in flags and "--python-version 3.11" in flags
    assert "-o requirements/image.txt" in make
