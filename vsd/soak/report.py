"""The soak's report: a JSON-able dict (``--json``) and a table for people."""

from __future__ import annotations

import time

from vsd.soak import checks
from vsd.soak.scenario import REACTION_S

RSS_LIMIT_MB = 5.0


def build_report(soak) -> dict:
    warmup_s = min(30.0, max(10.0, 0.2 * soak.duration_s))
    runs = []
    crashes = 0
    tbs_total = 0
    for r in soak.runs:
        tbs = checks.tracebacks(r.stderr())
        tbs_total += len(tbs)
        crash = r.exit_code is not None and r.ended_by != "daemon_killed" and (
            r.exit_code < 0 or (r.ended_by is None and r.exit_code != 0))
        crash = crash or "control loop crashed" in r.stderr()
        crashes += int(crash)
        child = {}
        for pid, series in r.watch.child_rss.items():
            child[str(pid)] = {"cmd": r.watch.child_names.get(pid, "?")[:80],
                               **checks.rss_growth(series, warmup_s)}
        runs.append({"index": r.index, "pid": r.pid, "exit_code": r.exit_code, "ended_by": r.ended_by,
                     "crash": crash, "tracebacks": tbs, "rss": checks.rss_growth(r.watch.rss, warmup_s),
                     "children": child, "stderr": str(r.err_path),
                     "rss_series_mb": [[round(t, 1), round(m, 2)] for t, m in r.watch.rss]})
    measured = [x for x in runs if x["rss"].get("growth_mb") is not None]
    longest = max(measured, key=lambda x: x["rss"]["span_s"]) if measured else None
    kinds = [f.name for f in soak.faults]
    done = sorted({r["fault"] for r in soak.records if r["fault"] in kinds})
    failed = [r for r in soak.records if not r.get("ok")]
    checks_out = {
        "faults_all_ok": {"ok": bool(soak.records) and not failed,
                          "detail": f"{len(soak.records) - len(failed)} of {len(soak.records)} faults passed"},
        "crashes": {"ok": crashes == 0, "detail": f"{crashes} crash(es)"},
        "tracebacks": {"ok": tbs_total == 0, "detail": f"{tbs_total} traceback(s) in the daemon's stderr"},
        "rss_growth": {"ok": longest is None or longest["rss"]["growth_mb"] <= RSS_LIMIT_MB,
                       "measured": longest is not None,
                       "detail": (f"{longest['rss']['growth_mb']:+.2f} MB over {longest['rss']['span_s']:g} s "
                                  f"after {warmup_s:g} s warm-up (run {longest['index']}; limit {RSS_LIMIT_MB:g} MB)")
                       if longest else "not measured: no run long enough after warm-up"},
        "no_leftover_processes": {"ok": not soak.leftovers,
                                  "detail": ", ".join(f"{p} {n[:60]}" for p, n in soak.leftovers) or "none"},
        "daemon_lifecycle": {"ok": not soak.problems,
                             "detail": "; ".join(soak.problems) or "started, servoed, stopped with exit 0 on SIGTERM"},
    }
    ok = all(c["ok"] for c in checks_out.values())
    return {
        "robot": soak.robot, "config": soak.config_path or "<embedded default>", "seed": soak.seed,
        "light": soak.light, "duration_s": soak.duration_s,
        "elapsed_s": round(time.monotonic() - soak.t0, 1), "reaction_budget_s": REACTION_S,
        "fault_kinds": kinds, "fault_kinds_injected": done,
        "fault_kinds_not_reached": [k for k in kinds if k not in done],
        "faults": soak.records, "runs": runs, "checks": checks_out, "notes": soak.notes, "ok": ok,
        "workdir": str(soak.workdir),
    }


def _ms(x) -> str:
    return "-" if x is None else f"{x:.0f}"


def format_table(rep: dict) -> str:
    lines = [f"vsd soak --robot {rep['robot']}: {rep['config']}, seed {rep['seed']}, "
             f"{rep['elapsed_s']:g} s, {len(rep['faults'])} faults"
             + (" (light: no SCHED_FIFO)" if rep["light"] else ""),
             f"{'#':>3} {'t s':>6} {'fault':22} {'event':>6} {'mode':>6} {'budget':>6} {'rest':>5} "
             f"{'v/vmax':>6} {'a/amax':>6} {'recovery':>14} {'exit':>4}  result",
             ]
    for i, r in enumerate(rep["faults"], 1):
        re_ = r.get("reaction", {})
        rest = r.get("rest", {}).get("ok")
        lim = r.get("limits", {})
        rec = r.get("recovery")
        rec_s = "-" if rec is None else (f"{rec['how'][:7]} {_ms(rec.get('ms'))}" if rec["ok"] else "FAILED")
        lines.append(
            f"{i:>3} {r['t_s']:>6.1f} {r['fault']:22} {_ms(re_.get('event_ms')):>6} {_ms(re_.get('mode_ms')):>6} "
            f"{_ms(re_.get('deadline_ms')):>6} {('-' if rest is None else 'yes' if rest else 'NO'):>5} "
            f"{lim.get('velocity', float('nan')):>6.2f} {lim.get('acceleration_daemon', float('nan')):>6.2f} "
            f"{rec_s:>14} {str(r.get('exit_code', '-')):>4}  {'ok' if r.get('ok') else 'FAIL'}")
        for f in r.get("failures", []):
            lines.append(f"{'':>11}- {f}")
    lines.append("event/mode/budget: ms from injection to the event / mode on zenoh, and the allowed "
                 f"(configured detection + {REACTION_S * 1e3:g} ms)")
    if rep["fault_kinds_not_reached"]:
        lines.append(f"not reached in this run: {', '.join(rep['fault_kinds_not_reached'])}")
    for n in rep.get("notes", []):
        lines.append(f"note: {n}")
    for name, c in rep["checks"].items():
        lines.append(f"{'ok  ' if c['ok'] else 'FAIL'} {name}: {c['detail']}")
    for r in rep["runs"]:
        for tb in r["tracebacks"]:
            lines.append(f"     traceback in daemon run {r['index']}: {tb}")
    lines.append(f"soak {'PASSED' if rep['ok'] else 'FAILED'} (details: {rep['workdir']})")
    return "\n".join(lines)
