"""``make study`` (``python -m pipeline.stages.study``): the robustness study (see :mod:`pipeline.ops.study`).

Every variant of params ``study.variants`` is a DVC experiment of the real stages,
``dvc exp run --temp -n study-<variant> -S ...``, run one after the other on the current
workspace (its params and outputs are left as they are). An experiment of an earlier study on the
same commit is replaced. A variant that fails is reported and the others go on. Each experiment's
reports are read back from its experiment commit and compared in reports/study.json and
reports/study.md. Not a DVC stage: each variant costs what its change reruns of ``dvc repro``
(a few minutes for a training change, about two for an alarm change), and its result decides
params, it does not feed them.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

from pipeline.common.io import run_stage, write_json
from pipeline.common.params import block, load_params
from pipeline.ops.study import EXP_PREFIX, check_variants, exp_run_args, study_row, table_md

REPORT, TABLE = "reports/study.json", "reports/study.md"
READS = {"headline": "reports/headline.json", "generalization": "reports/generalization.json",
         "soak": "reports/soak.json"}


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], check=True, capture_output=True, text=True).stdout


def _experiments() -> dict[str, str]:
    """{experiment name: ref} of the DVC experiments whose baseline is the current commit."""
    head = _git("rev-parse", "HEAD").strip()
    prefix = f"refs/exps/{head[:2]}/{head[2:]}/"
    out = {}
    for line in _git("for-each-ref", "--format=%(refname)", prefix).splitlines():
        out[line[len(prefix):]] = line
    return out


def _read(ref: str, path: str) -> dict | None:
    """A JSON report of an experiment commit; None when it is missing or not a JSON object."""
    try:
        data = json.loads(_git("show", f"{ref}:{path}"))
    except (subprocess.CalledProcessError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


def main() -> int:
    params = load_params()
    variants = check_variants(block(params, "study").get("variants"), params)
    model_name = str(block(params, "track").get("model_name") or "") or None
    dvc = [sys.executable, "-m", "dvc"]
    env = {**os.environ, "DVC_NO_ANALYTICS": "1"}
    old = _experiments()
    stale = [EXP_PREFIX + name for name in variants if EXP_PREFIX + name in old]
    if stale:
        res = subprocess.run([*dvc, "exp", "remove", *stale], capture_output=True, text=True, env=env)
        if res.returncode != 0:
            raise RuntimeError(f"dvc exp remove {' '.join(stale)} failed (exit {res.returncode}): "
                               f"{(res.stderr or res.stdout).strip()[-2000:]}")
    rows, errors = {}, {}
    for name, leaves in variants.items():
        t0 = time.perf_counter()
        args = exp_run_args(name, leaves, model_name)
        print(f"study: {name}: {shlex.join(['dvc', *args])}", file=sys.stderr)
        res = subprocess.run([*dvc, *args], capture_output=True, text=True, env=env)
        ref = _experiments().get(EXP_PREFIX + name)
        if res.returncode != 0 or ref is None:
            tail = (res.stderr or res.stdout).strip().splitlines()[-3:]
            errors[name] = f"dvc exp run failed (exit {res.returncode}): {' / '.join(tail)}"
            print(f"study: {name}: {errors[name]}", file=sys.stderr)
            continue
        reports = {key: _read(ref, path) for key, path in READS.items()}
        if reports["headline"] is None:
            errors[name] = f"the experiment {EXP_PREFIX + name} has no {READS['headline']}"
            continue
        rows[name] = study_row(reports["headline"], reports["generalization"], reports["soak"])
        r = rows[name]
        print(f"study: {name}: test {r['bacc_test']}, ood mean {r['bacc_ood']}, soak {r['soak_fa']} false "
              f"alarms ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    write_json(REPORT, {"variants": {n: [[k, v] for k, v in leaves] for n, leaves in variants.items()},
                        "rows": rows, "errors": errors})
    Path(TABLE).write_text(table_md(rows, variants, errors))
    print(f"study: {len(rows)} of {len(variants)} variants -> {TABLE} (dvc exp show: the experiments "
          f"{EXP_PREFIX}*)", file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    run_stage(main)
