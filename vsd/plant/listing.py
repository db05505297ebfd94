"""Who is on the plant: live daemons (liveliness tokens) and their status, by name pattern.

Every daemon answers on its own concrete keys (``vsd/<name>/status``), so one query on
``vsd/<pattern>/status`` gets one reply per daemon, told apart by the reply's key.
"""

from __future__ import annotations

import json

from vsd.telemetry import keys

_BAD = set("/?#$ ")


def name_pattern(text: str) -> str | None:
    """The key chunk for a ``--name`` that may be a pattern: ``*`` (every daemon), or a chunk
    with ``*`` inside (``cell-a-*``, written ``cell-a-$*`` in zenoh's key-expression syntax).
    None when ``text`` is not one chunk (``/``, ``?``, ``#``, ``$`` or spaces, ``**``)."""
    if not text or any(c in _BAD for c in text) or "**" in text:
        return None
    if text == "*" or "*" not in text:
        return text
    return text.replace("*", "$*")


def is_pattern(text: str) -> bool:
    return "*" in text


def name_of(key: str) -> str:
    """``vsd/<name>/...`` -> ``<name>``."""
    parts = str(key).split("/")
    return parts[1] if len(parts) > 1 and parts[0] == "vsd" else str(key)


def live_names(session, pattern: str, timeout_s: float) -> list[str]:
    """Names whose liveliness token ``vsd/<name>/alive`` matches ``pattern`` (sorted)."""
    names = set()
    for r in session.liveliness().get(keys.alive(pattern), timeout=timeout_s):
        if r.ok is not None:
            names.add(name_of(r.ok.key_expr))
    return sorted(names)


def statuses(session, pattern: str, timeout_s: float) -> dict[str, "dict | str"]:
    """Each answering daemon's status (a dict), or the error text it replied with."""
    out: dict[str, dict | str] = {}
    for r in session.get(keys.status(pattern), timeout=timeout_s):
        if r.ok is not None:
            name = name_of(r.ok.key_expr)
            try:
                out[name] = json.loads(r.ok.payload.to_bytes())
            except ValueError:
                out[name] = "status is not JSON"
        else:
            out.setdefault(f"?{len(out)}", r.err.payload.to_bytes().decode("utf-8", "replace"))
    return out


def rows(names: list[str], status: dict) -> list[dict]:
    """One row per live daemon (plus any that answered a status without a visible token)."""
    out = []
    for name in sorted(set(names) | {n for n in status if not n.startswith("?")}):
        st = status.get(name)
        row = {"name": name, "alive": name in names}
        if isinstance(st, dict):
            z = st.get("zenoh") if isinstance(st.get("zenoh"), dict) else {}
            row.update(mode=st.get("mode"), law=st.get("law"), feature_error_px=st.get("feature_error_px"),
                       host=st.get("host"), router_connected=z.get("router_connected"))
        else:
            row["status"] = st if isinstance(st, str) else "no status reply"
        out.append(row)
    return out


def format_rows(table: list[dict]) -> str:
    """A fixed-width table: name, mode, law, error, host."""
    lines = [f"{'NAME':20s} {'MODE':10s} {'LAW':8s} {'ERROR px':>9s}  HOST"]
    for r in table:
        err = r.get("feature_error_px")
        err_s = f"{err:9.2f}" if isinstance(err, (int, float)) else f"{'-':>9s}"
        if "status" in r:
            lines.append(f"{r['name']:20s} {'?':10s} {'?':8s} {err_s}  ({r['status']})")
        else:
            lines.append(f"{r['name']:20s} {str(r.get('mode') or '-'):10s} {str(r.get('law') or '-'):8s} {err_s}  "
                         f"{r.get('host') or '-'}")
    return "\n".join(lines)
