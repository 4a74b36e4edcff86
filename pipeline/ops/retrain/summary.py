"""A retrain's summary: what it took in, the pipeline's metrics before and after, the gate's
decision; written to ``data/retrain/last.json`` and ``history/<run id>.json``, and as a few
lines for people."""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.ops.retrain.files import read_json_or_none, write_atomic
from pipeline.ops.retrain.layout import Layout


def snapshot(repo: Path) -> dict:
    """Metrics and gate outcome of the pipeline's last run (reports/)."""
    m = read_json_or_none(repo / "reports/metrics.json") or {}
    t = read_json_or_none(repo / "reports/mlflow.json") or {}
    det = m.get("lstm_rf", {}) if isinstance(m, dict) else {}
    rule = det.get("alarm_rule") or {} if isinstance(det, dict) else {}
    return {"balanced_accuracy": det.get("balanced_accuracy"), "f1": det.get("f1"),
            "false_alarms_per_hour": rule.get("false_alarms_per_hour"),
            "detection_delay_steps_median": rule.get("detection_delay_steps_median"),
            "model_version": t.get("model_version"), "champion_version": t.get("champion_version"),
            "run_id": t.get("run_id")}


def build_summary(layout: Layout, journal: dict, message: str) -> dict:
    """The summary of a journaled run at the phase it reached; ``after`` and the gate's decision
    once a run that added flights is done."""
    items = journal["items"]
    after = snapshot(layout.repo) if journal.get("phase") == "done" and any(
        it["kind"] == "add" for it in items) else None
    gate = read_json_or_none(layout.repo / "reports/mlflow.json") if after else None
    return {"run_id": journal["run_id"], "incoming": journal["incoming"], "phase": journal["phase"],
            "recovered": bool(journal.get("recovered")), "message": message,
            "added": [{"file": it["dst"], "from": it["src"], "flights": it["flights"]}
                      for it in items if it["kind"] == "add"],
            "quarantined": [{"file": it["dst"], "from": it["src"], "reason": it["reason"]}
                            for it in items if it["kind"] == "quarantine"],
            "duplicates": [{"file": it["dst"], "from": it["src"], "reason": it["reason"]}
                           for it in items if it["kind"] == "duplicate"],
            "stale_locks": list(journal.get("stale_locks", [])),
            "notes": journal.get("notes", []), "before": journal.get("before"), "after": after,
            "promoted": None if gate is None else bool(gate.get("promoted")),
            "gate_reason": None if gate is None else gate.get("reason"),
            "challenger": None if gate is None else gate.get("challenger"),
            "champion": None if gate is None else gate.get("champion")}


def write_summary(layout: Layout, summary: dict) -> None:
    """``last.json`` and ``history/<run id>.json`` in the state folder, atomically."""
    text = json.dumps(summary, indent=2, sort_keys=True, default=str) + "\n"
    write_atomic(layout.state_dir / "history" / f"{summary['run_id']}.json", text)
    write_atomic(layout.state_dir / "last.json", text)


def format_summary(s: dict) -> str:
    """The summary as a few lines for people (an interrupted run finished first comes first)."""
    if "error" in s:
        return f"retrain: {s['error']}"
    lines = [format_summary(s["recovered_run"])] if s.get("recovered_run") else []
    lines += [f"retrain {s['run_id']}{' (dry run)' if s.get('dry_run') else ''}"
              f"{' (recovered an interrupted run)' if s.get('recovered') else ''}: {len(s['added'])} added, "
              f"{len(s['quarantined'])} quarantined, {len(s['duplicates'])} duplicates"]
    for key, verb in (("added", "add"), ("quarantined", "quarantine"), ("duplicates", "duplicate")):
        for it in s[key]:
            extra = f" ({len(it['flights'])} flights)" if key == "added" else f": {it['reason']}"
            lines.append(f"  {verb:10s} {it['from']} -> {it['file']}{extra}")
    for it in s.get("stale_locks", []):
        lines.append(f"  stale lock {it['file']} -> {it['moved_to']}: {it['reason']}")
    lines += [f"  note       {n}" for n in s.get("notes", [])]
    if s.get("message"):
        lines.append(f"  {s['message']}")
    b, a = s.get("before") or {}, s.get("after")
    if a:
        def f(x):
            return "n/a" if x is None else f"{x:.4f}" if isinstance(x, float) else str(x)
        lines.append(f"  balanced accuracy (own test set): before {f(b.get('balanced_accuracy'))}, "
                     f"after {f(a.get('balanced_accuracy'))}; false alarms/h before "
                     f"{f(b.get('false_alarms_per_hour'))}, after {f(a.get('false_alarms_per_hour'))}")
        lines.append(f"  model v{a.get('model_version')}: {'PROMOTED' if s.get('promoted') else 'not promoted'}"
                     f" -- {s.get('gate_reason')}; champion is v{a.get('champion_version')}")
    return "\n".join(lines)
