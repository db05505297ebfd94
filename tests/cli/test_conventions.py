"""Command-line conventions (issue 17): --version, python -m vsd, --log-level/-v before or
after the command, bash completion, help texts without cut sentences or reStructuredText
markup, defaults shown in vsd emulate ... --help."""

from __future__ import annotations

import argparse
import logging
import re
import subprocess
import sys
from importlib import metadata

import pytest

from vsd.cli.helptext import doc_summary, walk
from vsd.cli.main import build_parser, main as vsd_main


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        vsd_main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"vsd {metadata.version('vsd')}"


def test_python_m_vsd_is_the_command_line(tmp_path):
    out = subprocess.run([sys.executable, "-m", "vsd", "--version"], capture_output=True, text=True,
                         timeout=60, cwd=tmp_path)
    assert out.returncode == 0 and out.stdout.startswith("vsd ")


@pytest.mark.parametrize("argv, level", [
    (["--log-level", "error", "run"], "error"), (["run", "--log-level", "debug"], "debug"),
    (["-v", "sim", "--law", "ibvs", "--case", "general"], "debug"), (["status", "-v"], "debug"),
    (["run"], None),
])
def test_log_level_before_or_after_the_command(argv, level):
    assert build_parser().parse_args(argv).log_level == level


def test_log_level_sets_the_root_logger(monkeypatch, capsys):
    monkeypatch.delenv("VSD_LOG_LEVEL", raising=False)
    root = logging.getLogger()
    before = root.level
    try:
        assert vsd_main(["--log-level", "debug", "completion", "bash"]) == 0
        assert root.level == logging.DEBUG
        assert vsd_main(["completion", "bash"]) == 0
        assert root.level == logging.DEBUG  # the environment carries it (as to child processes)
        monkeypatch.delenv("VSD_LOG_LEVEL")
        assert vsd_main(["completion", "bash"]) == 0
        assert root.level == logging.WARNING
    finally:
        root.setLevel(before)
    capsys.readouterr()


def complete(script: str, line: str) -> list[str]:
    """What the generated bash completion offers for ``line`` (cursor at its end)."""
    prog = ('source "$1"; read -ra COMP_WORDS <<< "$2"; [[ "$2" == *" " ]] && COMP_WORDS+=(""); '
            'COMP_CWORD=$((${#COMP_WORDS[@]}-1)); _vsd_complete; printf "%s\\n" "${COMPREPLY[@]}"')
    out = subprocess.run(["bash", "-c", prog, "_", script, line], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    return [x for x in out.stdout.splitlines() if x]


def test_bash_completion_script(tmp_path, capsys):
    assert vsd_main(["completion", "bash"]) == 0
    script = tmp_path / "vsd.bash"
    script.write_text(capsys.readouterr().out)
    assert subprocess.run(["bash", "-n", str(script)], timeout=30).returncode == 0
    from vsd.control.laws import LAWS

    assert complete(str(script), "vsd ru") == ["run"]
    assert set(complete(str(script), "vsd emulate ")) >= {"ur", "dynamixel"}
    assert set(complete(str(script), "vsd sim --law ")) == set(LAWS)
    assert "ur-emulated" in complete(str(script), "vsd run --config ur-")
    assert set(complete(str(script), "vsd -v bench ")) >= {"loop", "laws", "tracker", "ur"}
    assert complete(str(script), "vsd run --until") == ["--until-converged"]


_MARKUP = re.compile(r"``|:(mod|func|class|meth|attr):`")


def test_help_texts_have_no_markup_and_descriptions_are_whole_sentences():
    for path, parser in walk(build_parser()):
        texts = [parser.description or ""] + [a.help for a in parser._actions
                                              if a.help and a.help is not argparse.SUPPRESS]
        for text in texts:
            assert not _MARKUP.search(text), (path, text)
        if parser.description:
            assert parser.description.rstrip().endswith((".", ")")), (path, parser.description)


@pytest.mark.parametrize("name", ["dynamixel", "flood", "laws", "loop", "step", "tracker", "ur", "wake", "record"])
def test_bench_descriptions_are_the_whole_first_paragraph(name, capsys):
    import importlib

    module = importlib.import_module(f"vsd.bench.{name}")
    with pytest.raises(SystemExit):
        module.main(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    summary = doc_summary(module.__doc__)
    assert summary in out and summary.endswith((".", ")")) and "``" not in out


def test_doc_summary_joins_the_paragraph_and_drops_markup():
    doc = "``vsd bench x``: the :mod:`vsd.y` loop under each kind of\nload, in one run (issue 12).\n\nMore."
    assert doc_summary(doc) == "The vsd.y loop under each kind of load, in one run."


@pytest.mark.parametrize("emulator, shown", [("ur", "(default: 127.0.0.1)"), ("ur", "(default: 0)"),
                                             ("dynamixel", "(default: 0)")])
def test_emulate_help_shows_defaults(emulator, shown, capsys):
    with pytest.raises(SystemExit):
        vsd_main(["emulate", emulator, "--help"])
    assert shown in " ".join(capsys.readouterr().out.split())
