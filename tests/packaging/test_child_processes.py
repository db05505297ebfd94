"""Child processes started with ``python -m``/``-c`` import the installed vsd, never a ``vsd/``
folder in the working directory (issue 17: from the repository root after ``pip install .``,
the source folder vsd/, which has no sim_drivers, shadowed the installed package).

The tests run each launcher from a directory holding a decoy ``vsd`` package that fails on
import: a child that puts the working directory first on sys.path dies on it."""

from __future__ import annotations

import pytest

from vsd.sim_drivers.dynamixel_emulator.launcher import EmulatorProcess as DynamixelEmulator
from vsd.sim_drivers.ur_emulator.process import EmulatorProcess as UREmulator, free_loopback_address


@pytest.fixture
def decoy_cwd(tmp_path, monkeypatch):
    pkg = tmp_path / "vsd"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("raise ImportError('the decoy vsd/ in the working directory was imported')\n")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_dynamixel_emulator_ignores_a_vsd_folder_in_the_working_directory(decoy_cwd):
    emu = DynamixelEmulator(str(decoy_cwd / "link"), ids=(1,))
    try:
        assert "ready" in emu.ready_line
    finally:
        emu.stop()


def test_ur_emulator_ignores_a_vsd_folder_in_the_working_directory(decoy_cwd):
    emu = UREmulator(free_loopback_address(200, 32))
    emu.kill()
    assert emu.proc.returncode is not None

