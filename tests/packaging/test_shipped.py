"""Example configs and cases ship as package data and are found by name from any directory
(issue 17: ``vsd bench ur`` failed on a normal install, configs/ was not in the wheel)."""

from __future__ import annotations

import ast
import fnmatch
from pathlib import Path

import pytest

from vsd.config import load_config
from vsd.errors import ConfigError
from vsd.shipped import case_names, config_names, configs_dir, resolve_case, resolve_config

REPO = Path(__file__).resolve().parents[2]


def test_every_repository_config_is_shipped_and_loads(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # not the repository: names must not depend on the cwd
    names = {p.stem for p in (REPO / "configs").glob("*.toml")}
    assert names and set(config_names()) == names
    for name in names:
        for spelling in (name, f"{name}.toml", f"configs/{name}.toml"):
            path = resolve_config(spelling)
            assert Path(path).is_file() and Path(path).parent == configs_dir()
        load_config(resolve_config(name))


def test_every_repository_case_is_shipped(tmp_path, monkeypatch):
    from vsd.sim.cases import load_case_file

    monkeypatch.chdir(tmp_path)
    names = {p.stem for p in (REPO / "configs" / "cases").glob("*.toml")}
    assert names and set(case_names()) == names
    for name in names:
        load_case_file(resolve_case(name))
        assert Path(resolve_case(f"configs/cases/{name}.toml")).is_file()


def test_an_existing_file_wins_and_none_stays_the_embedded_default(tmp_path, monkeypatch):
    mine = tmp_path / "configs" / "ur-emulated.toml"
    mine.parent.mkdir()
    mine.write_text("")
    monkeypatch.chdir(tmp_path)
    assert resolve_config("configs/ur-emulated.toml") == "configs/ur-emulated.toml"
    assert resolve_config(None) is None


def test_an_unknown_name_is_one_config_error_naming_the_shipped_ones(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as exc:
        resolve_config("no-such-config")
    assert exc.value.key == "--config" and "ur-emulated" in str(exc.value)
    with pytest.raises(ConfigError):
        resolve_config("/nonexistent/dir/x.toml")
    with pytest.raises(ConfigError) as exc:
        resolve_case("no-such-case")
    assert "desk-dots" in str(exc.value)


def _package_data() -> dict[str, list[str]]:
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "package_data":
            return ast.literal_eval(node.value)
    raise AssertionError("setup.py has no package_data")


def test_setup_package_data_covers_every_file_under_configs():
    """What a wheel takes from configs/: the patterns of setup.py (for vsd.configs and for every
    package) must match every data file there, sub-folders included."""
    data = _package_data()
    patterns = data.get("vsd.configs", []) + data.get("", [])
    files = [p.relative_to(REPO / "configs").as_posix() for p in (REPO / "configs").rglob("*")
             if p.is_file() and p.suffix != ".py" and "__pycache__" not in p.parts]
    assert files
    missing = [f for f in files if not any(fnmatch.fnmatchcase(f, pat) and f.count("/") == pat.count("/")
                                           for pat in patterns)]
    assert not missing, f"not shipped by setup.py's package_data: {missing}"
