"""``make exps``: the DVC experiments side by side, one row per number, one column per experiment.

    python -m pipeline.reports.exps [--width N] [dvc exp show options, e.g. -A, -n 3, --rev main]

reads ``dvc exp show --json`` and prints the headline's numbers (reports/headline.json, in the order
of :data:`~pipeline.reports.headline.HEADLINE_KEYS`, then any other metric) and the params that
differ between the experiments shown as rows, and the experiments (the workspace, each baseline
commit, its experiments, in DVC's order) as columns headed by their name and short commit. The
experiments wrap into blocks of columns, each repeating the row names, so that every line fits the
terminal's width in characters (``shutil.get_terminal_size``, 80 when it is not known). DVC's own
table cannot: it shows all of params.yaml (about 180 params) and a hash per dependency, one column
each, and squeezes what does not fit into "…".

:func:`exps_table` is the formatting (pure, on the parsed JSON); :func:`main` runs DVC.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from typing import Any, Iterator, Mapping, Sequence

from pipeline.reports.headline import HEADLINE_KEYS, METRICS_FILE

PARAMS_FILE = "params.yaml"
"""The params file whose params are named without their file."""
GAP = "  "
"""Between two columns."""
MISSING = "-"
"""A cell without a value (a metric its experiment lacks, a null, a param it does not have)."""
MIN_CELL = 8
"""The narrowest a column is cut to on a very narrow terminal (characters)."""


def _flatten(d: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """The leaves of nested mappings as (dotted key, value)."""
    if isinstance(d, Mapping):
        for k, v in d.items():
            yield from _flatten(v, f"{prefix}{k}.")
    else:
        yield prefix[:-1], d


def _file_values(files: Mapping[str, Any] | None, named: set[str]) -> dict[str, Any]:
    """``{"path": {"data": {...}}}`` of one experiment's metrics or params as flat values: a key of a
    file in ``named`` is named ``path:key``, of another file as it is."""
    out = {}
    for path, result in (files or {}).items():
        for key, value in _flatten((result or {}).get("data") or {}):
            out[f"{path}:{key}" if path in named else key] = value
    return out


def _entries(exp_show: Sequence[Mapping[str, Any]]) -> Iterator[tuple[Mapping[str, Any], str | None]]:
    """The baseline entries and their experiments' entries, in DVC's order, each with its executor's
    state when that is not "success" (queued, running, failed), else None."""
    for baseline in exp_show:
        yield baseline, None
        for exp_range in baseline.get("experiments") or []:
            state = (exp_range.get("executor") or {}).get("state")
            for entry in exp_range.get("revs") or []:
                yield entry, None if state in (None, "success") else state


def _prefixed(exp_show: Sequence[Mapping[str, Any]], kind: str, own_file: str) -> set[str]:
    """The files of ``kind`` (metrics, params) whose keys are named with their path: none when
    one file has them all, else every file but ``own_file``."""
    files = {path for e, _ in _entries(exp_show) for path in ((e.get("data") or {}).get(kind) or {})}
    return set() if len(files) <= 1 else files - {own_file}


def experiments(exp_show: Sequence[Mapping[str, Any]]) -> tuple[list[dict], list[str]]:
    """The experiments of ``dvc exp show --json`` (a list of baseline entries, each with ``rev``,
    ``name``, ``data`` (``metrics``, ``params``: ``{file: {"data": ...}}``), ``error`` and
    ``experiments``: ranges of ``revs`` entries of the same shape) in DVC's order: each
    ``{"name", "rev", "metrics", "params"}`` (rev: the commit's first 7 characters, "-" for the
    workspace; the name followed by the state of an experiment queued, running or failed; metrics
    and params flat, named ``path:key`` when several files hold them, except reports/headline.json's
    and params.yaml's). Entries without data are left out and named in the second list with why."""
    metric_files, param_files = _prefixed(exp_show, "metrics", METRICS_FILE), _prefixed(exp_show, "params", PARAMS_FILE)
    cols, left_out = [], []
    for entry, state in _entries(exp_show):
        rev = str(entry.get("rev") or "")
        name = entry.get("name") or (rev if rev == "workspace" else rev[:7])
        name = f"{name} ({state})" if state else name
        data = entry.get("data")
        if not data:
            err = entry.get("error") or {}
            left_out.append(f"{name}: {err.get('msg') or err.get('type') or 'no data'}")
            continue
        cols.append({"name": str(name), "rev": MISSING if rev == "workspace" else rev[:7],
                     "metrics": _file_values(data.get("metrics"), metric_files),
                     "params": _file_values(data.get("params"), param_files)})
    return cols, left_out


def format_value(v: Any, precision: int = 5) -> str:
    """A cell: a float to ``precision`` significant digits (DVC's tables' default), a list or
    mapping as compact JSON, None as :data:`MISSING`."""
    if v is None:
        return MISSING
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.{precision}g}"
    if isinstance(v, (list, dict)):
        return json.dumps(v, separators=(",", ":"))
    return str(v)


def _rows(cols: list[dict]) -> tuple[list[str], list[str]]:
    """The metric rows (the headline's keys in order, then the others sorted) and the params that
    differ between the columns (sorted); a metric no column has is no row."""
    metric_names = {k for c in cols for k, v in c["metrics"].items() if v is not None}
    metrics = [k for k in HEADLINE_KEYS if k in metric_names] + sorted(metric_names - set(HEADLINE_KEYS))
    param_names = sorted({k for c in cols for k in c["params"]})
    changed = [k for k in param_names if len({json.dumps(c["params"].get(k), sort_keys=True) for c in cols}) > 1]
    return metrics, changed


def _cut(s: str, width: int) -> str:
    """``s`` in at most ``width`` characters, cut with "…"."""
    return s if len(s) <= width else s[:max(width - 1, 0)] + "…"


def exps_table(exp_show: Sequence[Mapping[str, Any]], width: int = 80, precision: int = 5) -> str:
    """The table of ``dvc exp show --json`` (parsed) for a terminal ``width`` characters wide: rows
    ``Experiment`` and ``rev``, a rule, the metrics, a rule, the changed params; columns the row
    names, then the experiments, as many per block as fit (a block's lines at most ``width``
    characters; a cell or row name that alone would not fit is cut with "…"). Blocks are
    separated by an empty line; the experiments without data are listed last. Pure."""
    cols, left_out = experiments(exp_show)
    if not cols:
        return "no experiments" + "".join(f"\n{_cut(s, width)}" for s in left_out) + "\n"
    metrics, params = _rows(cols)
    labels = ["Experiment", "rev", *metrics, *params]
    label_w = min(max(map(len, labels)), max(MIN_CELL, width // 2))
    cell_w = max(MIN_CELL, width - label_w - len(GAP))
    cells = [[_cut(s, cell_w) for s in (c["name"], c["rev"], *(format_value(c["metrics"].get(k), precision)
                                                                for k in metrics),
                                        *(format_value(c["params"].get(k), precision) for k in params))]
             for c in cols]
    widths = [max(map(len, col)) for col in cells]

    blocks, block, used = [], [], label_w
    for i, w in enumerate(widths):
        if block and used + len(GAP) + w > width:
            blocks.append(block)
            block, used = [], label_w
        block.append(i)
        used += len(GAP) + w
    blocks.append(block)

    out = []
    rule_at = {2, 2 + len(metrics)} if params else {2}
    for b in blocks:
        if out:
            out.append("")
        for r, label in enumerate(labels):
            if r in rule_at:
                out.append(GAP.join(["-" * label_w, *("-" * widths[i] for i in b)]))
            line = GAP.join([_cut(label, label_w).ljust(label_w), *(cells[i][r].ljust(widths[i]) for i in b)])
            out.append(line.rstrip())
    if left_out:
        out += ["", "not shown:"] + [_cut(f"  {s}", width) for s in left_out]
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Print :func:`exps_table` of ``dvc exp show --json`` run here with the options given."""
    parser = argparse.ArgumentParser(prog="python -m pipeline.reports.exps", description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=None,
                        help="characters per line (default: the terminal's width, 80 if unknown)")
    args, dvc_args = parser.parse_known_args(argv)
    width = args.width or shutil.get_terminal_size((80, 24)).columns
    proc = subprocess.run([sys.executable, "-m", "dvc", "exp", "show", "--json", *dvc_args],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
        return proc.returncode
    sys.stdout.write(exps_table(json.loads(proc.stdout), width=width))
    return 0


if __name__ == "__main__":
    sys.exit(main())
