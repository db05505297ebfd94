"""Output paths checked before the work starts: a run or a simulation must not end in a
traceback (or the hardware exit code) because its report cannot be written."""

from __future__ import annotations

import os
from pathlib import Path


def plot_formats() -> tuple[str, ...]:
    """File extensions matplotlib can save a figure as (png, svg, pdf, ...), without the dot."""
    from matplotlib.backend_bases import FigureCanvasBase

    return tuple(sorted(FigureCanvasBase.get_supported_filetypes()))


def output_path_problem(option: str, path: str | None, formats: tuple[str, ...] = ()) -> str | None:
    """One line saying why ``path`` (the value of ``option``) cannot be written, else None.

    ``formats``: the extensions accepted (without the dot); empty accepts any name.  The file
    is not created: an existing one must be writable, a new one's folder must exist and be
    writable."""
    if path is None:
        return None
    p = Path(path)
    if p.is_dir():
        return f"{option}: {path} is a directory"
    if formats and p.suffix.lower().lstrip(".") not in formats:
        shown = ", ".join(f".{f}" for f in formats if f in ("png", "svg", "pdf")) or ", ".join(formats)
        what = f"unsupported file type {p.suffix!r}" if p.suffix else "no file extension"
        return f"{option}: {path}: {what} (use {shown}; all: {' '.join(formats)})"
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        return f"{option}: {path}: the folder {folder} does not exist"
    if p.exists():
        if not os.access(p, os.W_OK):
            return f"{option}: {path}: the file is not writable"
    elif not os.access(folder, os.W_OK | os.X_OK):
        return f"{option}: {path}: cannot create a file in {folder} (permission denied)"
    return None
