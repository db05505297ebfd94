"""Package metadata (issue 17): the vendor libraries are extras with environment markers, the
license is an SPDX expression with its file, the classifiers are real and honest."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from packaging.markers import Marker
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[2]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def names(reqs) -> set[str]:
    return {Requirement(r).name.lower() for r in reqs}


def test_vendor_libraries_are_extras_not_core_dependencies():
    core = names(PROJECT["dependencies"])
    assert not {"ur-rtde", "dynamixel-sdk", "pyserial"} & core
    extras = PROJECT["optional-dependencies"]
    assert names(extras["ur"]) == {"ur-rtde"}
    assert names(extras["dynamixel"]) == {"dynamixel-sdk", "pyserial"}
    assert {str(e) for r in extras["all"] for e in Requirement(r).extras} == {"ur", "dynamixel"}


@pytest.mark.parametrize("env, has_ur", [
    ({"python_version": "3.11", "platform_machine": "x86_64", "sys_platform": "linux"}, True),
    ({"python_version": "3.12", "platform_machine": "x86_64", "sys_platform": "linux"}, True),
    ({"python_version": "3.13", "platform_machine": "x86_64", "sys_platform": "linux"}, False),
    ({"python_version": "3.12", "platform_machine": "aarch64", "sys_platform": "linux"}, False),
])
def test_the_test_extra_takes_ur_rtde_only_where_a_wheel_exists(env, has_ur):
    pulled = set()
    for r in PROJECT["optional-dependencies"]["test"]:
        req = Requirement(r)
        if req.marker is None or req.marker.evaluate(env):
            pulled |= {req.name.lower() + f"[{e}]" for e in req.extras} or {req.name.lower()}
    assert ("vsd[ur]" in pulled) == has_ur
    assert "vsd[dynamixel]" in pulled  # pure Python: everywhere


def test_license_is_an_spdx_expression_with_its_file():
    assert PROJECT["license"] == "Apache-2.0"
    assert PROJECT["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert "Apache License" in text and "Version 2.0, January 2004" in text
    assert not any(c.startswith("License ::") for c in PROJECT["classifiers"])  # PEP 639: not both


def test_classifiers_are_valid_and_match_requires_python():
    trove = pytest.importorskip("trove_classifiers", reason="trove-classifiers not installed")
    assert set(PROJECT["classifiers"]) <= trove.classifiers
    versions = [c.rsplit(" ", 1)[1] for c in PROJECT["classifiers"]
                if c.startswith("Programming Language :: Python :: 3.")]
    assert versions == ["3.11", "3.12", "3.13"]
    assert PROJECT["requires-python"] == ">=3.11"
    assert "Operating System :: POSIX :: Linux" in PROJECT["classifiers"]


def test_markers_parse():
    for r in PROJECT["optional-dependencies"]["test"]:
        req = Requirement(r)
        if req.marker is not None:
            Marker(str(req.marker))
