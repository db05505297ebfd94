"""Help texts from docstrings, and the parser tree walked (completion, help checks).

A module docstring's first line is often cut mid-sentence and carries reStructuredText markup
(````vsd run````, ``:mod:`x```): ``doc_summary`` gives its whole first paragraph as plain text.
"""

from __future__ import annotations

import argparse
import re

_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")  # :mod:`vsd.x` -> vsd.x
_LITERAL = re.compile(r"``([^`]+)``|`([^`]+)`")
_PREFIX = re.compile(r"^vsd [a-z][a-z ]*: ")  # the prog name, which argparse prints already
_ISSUE = re.compile(r"\s*\(issues? [0-9, ]+\)")  # tracker references mean nothing to a user


def plain(text: str) -> str:
    """``text`` without reStructuredText roles and literals, whitespace collapsed."""
    text = _ROLE.sub(r"\1", text)
    text = _LITERAL.sub(lambda m: m.group(1) or m.group(2), text)
    text = _ISSUE.sub("", text)
    return " ".join(text.split())


def doc_summary(doc: str | None) -> str:
    """The first paragraph of a docstring as one plain sentence (for argparse descriptions):
    the leading ``vsd NAME:`` is dropped, the rest starts upper-case."""
    first = plain((doc or "").strip().split("\n\n")[0])
    first = _PREFIX.sub("", first)
    return first[:1].upper() + first[1:]


def subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The parser's subcommands by name (aliases excluded), in registration order."""
    out: dict[str, argparse.ArgumentParser] = {}
    for action in parser._actions:  # argparse has no public accessor for these
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                out[choice.dest] = action.choices[choice.dest]
    return out


def walk(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(path, parser) for the parser and every subcommand below it, depth first."""
    yield path, parser
    for name, sub in subcommands(parser).items():
        yield from walk(sub, path + (name,))


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """Appends "(default: X)" to an option's help unless the help already names its default
    (argparse's ArgumentDefaultsHelpFormatter would repeat it) or there is none to show."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("default" in text.lower() or not action.option_strings or action.nargs == 0
                or action.default in (None, argparse.SUPPRESS, "", [])):
            return text
        return f"{text} (default: %(default)s)"
