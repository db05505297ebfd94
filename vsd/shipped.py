"""The example configs and simulation cases shipped with the package, found by name.

The repository's ``configs/`` folder is installed as the package ``vsd.configs`` (setup.py), so
``--config ur-emulated``, ``--config ur-emulated.toml`` and the README's
``--config configs/ur-emulated.toml`` all work from any working directory, also from a
non-editable install.  An existing file always wins over a shipped name.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

from vsd.errors import ConfigError


def configs_dir() -> Path:
    """The folder of the shipped configs: the installed ``vsd.configs`` package, or, in a source
    checkout whose editable install predates it, the repository's ``configs/`` beside ``vsd/``."""
    spec = importlib.util.find_spec("vsd.configs")
    if spec is not None and spec.submodule_search_locations:
        return Path(list(spec.submodule_search_locations)[0])
    return Path(__file__).resolve().parents[1] / "configs"


def config_names() -> list[str]:
    """Names of the shipped daemon configs (file stems), sorted."""
    return sorted(p.stem for p in configs_dir().glob("*.toml"))


def case_names() -> list[str]:
    """Names of the shipped simulation case files (file stems), sorted."""
    return sorted(p.stem for p in (configs_dir() / "cases").glob("*.toml"))


def _shipped(arg: str, folder: Path, prefixes: tuple[str, ...]) -> Path | None:
    name = arg
    for prefix in prefixes:
        if name.startswith(prefix):
            name = name[len(prefix):]
            break
    if "/" in name:
        return None
    candidate = folder / (name if name.endswith(".toml") else f"{name}.toml")
    return candidate if candidate.is_file() else None


def resolve_config(arg: str | None) -> str | None:
    """``arg`` as a readable config path: an existing file as given, else the shipped config of
    that name.  None stays None (the embedded default).  ConfigError (key ``--config``) naming
    the shipped configs when neither exists."""
    if arg is None or Path(arg).exists():
        return arg
    found = _shipped(arg, configs_dir(), ("configs/", "./configs/"))
    if found is not None:
        return str(found)
    raise ConfigError("--config", f"cannot read {arg}: no such file, and no shipped config of that name "
                                  f"(shipped: {', '.join(config_names())})")


def resolve_case(arg: str) -> str:
    """``arg`` as a case-file path: an existing file as given, else the shipped case of that
    name (configs/cases/).  ConfigError (key ``--case-file``) when neither exists."""
    if Path(arg).exists():
        return arg
    found = _shipped(arg, configs_dir() / "cases", ("configs/cases/", "./configs/cases/", "cases/"))
    if found is not None:
        return str(found)
    raise ConfigError("--case-file", f"cannot read {arg}: no such file, and no shipped case of that name "
                                     f"(shipped: {', '.join(case_names())})")
