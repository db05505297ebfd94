"""Collects the implementations declared by every ``tests/contract/impl_*.py`` module."""

from __future__ import annotations

import importlib
import pkgutil

import tests.contract as pkg


def implementations(attr: str) -> list:
    found = []
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if info.name.startswith("impl_"):
            module = importlib.import_module(f"tests.contract.{info.name}")
            found.extend(getattr(module, attr, []))
    return found
