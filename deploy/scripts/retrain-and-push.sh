#!/usr/bin/env bash
# retrain-and-push.sh: the one wrapper that cron, systemd and GitHub Actions run.
#
#   INCOMING=/var/lib/hexfdi/incoming deploy/scripts/retrain-and-push.sh [--dry-run]
#
# 1. brings the clone up to date: git pull --ff-only, then dvc pull (data/raw/real, the
#    quarantine and the pipeline's outputs);
# 2. runs `hexfdi retrain --incoming "$INCOMING"` (which validates, adds, repros and gates);
# 3. when retrain trained (exit 0 or 4), or quarantined files without training (exit 3 with
#    changes): git add dvc.lock, the .dvc files, data/retrain and reports, `dvc push` (data
#    first, so no commit ever names data the remote lacks), then git commit and git push.
#
# Exit codes (deploy/README.md):
#   0  retrained and promoted, published; or nothing new (retrain's 3); or skipped because
#      another retrain is running (retrain's 5, or another copy of this wrapper)
#   4  retrained, champion kept (not promoted), published: a success, not an alarm
#   1  failed (retrain, dvc or git); 2 bad usage or configuration
#
# Environment:
#   INCOMING            folder with the new flight logs (required)
#   HEXFDI_REPO         the clone (default: the repo this script is in)
#   GIT_REMOTE          git remote to pull from and push to (default: origin)
#   GIT_BRANCH          branch to push (default: the checked-out branch)
#   HEXFDI_GIT_PULL     0 to skip the git pull --ff-only at the start (default: 1)
#   HEXFDI_STATUS_FILE  if set, "retrain_exit=N" and "published=yes|no" are appended to it
#                       (GitHub Actions passes $GITHUB_OUTPUT)
#   MLFLOW_TRACKING_URI optional: the MLflow server (default: sqlite <repo>/mlflow.db)
#   AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY: optional, for an S3 DVC remote (or use
#                       `dvc remote modify --local`)
# Any arguments (e.g. --dry-run) are passed on to `hexfdi retrain`; with --dry-run nothing is
# committed or pushed.
set -Eeuo pipefail

log() { printf '%s retrain-and-push: %s\n' "$(date -u +%Y-%m-%dT%H:%M:%SZ)" "$*" >&2; }
die() { local code=$1; shift; log "$*"; exit "$code"; }
# Any unexpected failure (git, dvc, ...) ends the run with exit 1 and names the command.
trap 'log "failed (line $LINENO): $BASH_COMMAND"; exit 1' ERR

status() {  # status KEY VALUE: report to the scheduler (GitHub Actions step outputs)
    if [[ -n "${HEXFDI_STATUS_FILE:-}" ]]; then
        printf '%s=%s\n' "$1" "$2" >>"$HEXFDI_STATUS_FILE"
    fi
}

# --- where, what --------------------------------------------------------------------------
script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
REPO=${HEXFDI_REPO:-$(cd "$script_dir/../.." && pwd)}
GIT_REMOTE=${GIT_REMOTE:-origin}
[[ -n "${INCOMING:-}" ]] || die 2 "INCOMING is not set (the folder with new flight logs)"
[[ -d "$INCOMING" ]] || die 2 "INCOMING=$INCOMING is not a directory"
INCOMING=$(cd "$INCOMING" && pwd)   # absolute: we cd into the repo below

cd "$REPO"
git rev-parse --git-dir >/dev/null 2>&1 || die 2 "$REPO is not a git clone"
# The project's venv first, so `hexfdi` and `dvc` are the locked versions.
if [[ -d "$REPO/.venv/bin" ]]; then
    export PATH="$REPO/.venv/bin:$PATH"
fi
export DVC_NO_ANALYTICS=1 MLFLOW_DISABLE_TELEMETRY=true
command -v hexfdi >/dev/null || die 2 "hexfdi not found: run 'make setup' in $REPO"
command -v dvc >/dev/null || die 2 "dvc not found: run 'make setup' in $REPO"
dvc remote default >/dev/null 2>&1 \
    || die 2 "no default DVC remote: see README.md, Scale-out (dvc remote add -d storage ...)"
GIT_BRANCH=${GIT_BRANCH:-$(git rev-parse --abbrev-ref HEAD)}
[[ "$GIT_BRANCH" != HEAD ]] || die 2 "detached HEAD: set GIT_BRANCH"

dry_run=0
for arg in "$@"; do
    if [[ "$arg" == --dry-run ]]; then dry_run=1; fi
done

# --- one wrapper at a time -----------------------------------------------------------------
# retrain locks itself (data/retrain/retrain.lock), but the git/dvc pulls before it and the
# publishing after it must not overlap another run either. This lock lives in .git/, so it
# is never committed, and it is a different file from retrain's.
exec 9>"$(git rev-parse --absolute-git-dir)/hexfdi-retrain-wrapper.lock"
if ! flock -n 9; then
    log "another retrain-and-push is running; skipped"
    status retrain_exit 5
    status published no
    exit 0
fi

# --- 1. up to date -------------------------------------------------------------------------
if [[ -e data/retrain/journal.json ]]; then
    # An interrupted retrain left work in this tree; retrain recovers it from the journal.
    # Pulling now could overwrite what it moved, so leave the tree as it is.
    log "data/retrain/journal.json present: skipping git/dvc pull, retrain recovers first"
else
    if [[ "${HEXFDI_GIT_PULL:-1}" != 0 ]]; then
        log "git pull --ff-only $GIT_REMOTE $GIT_BRANCH"
        git pull --ff-only --quiet "$GIT_REMOTE" "$GIT_BRANCH"
    fi
    # The flights themselves must come down: retrain checks new files against them.
    data_targets=()
    for f in data/raw/real.dvc data/quarantine.dvc; do
        if [[ -e "$f" ]]; then data_targets+=("$f"); fi
    done
    if ((${#data_targets[@]})); then
        log "dvc pull ${data_targets[*]}"
        dvc pull --quiet "${data_targets[@]}"
    fi
    # The pipeline's outputs only save time (dvc repro rebuilds what is missing).
    log "dvc pull --allow-missing (pipeline outputs)"
    dvc pull --quiet --allow-missing || log "warning: dvc pull of pipeline outputs failed; dvc repro rebuilds them"
fi

# --- 2. retrain ----------------------------------------------------------------------------
log "hexfdi retrain --incoming $INCOMING --repo $REPO${*:+ $*}"
rc=0
hexfdi retrain --incoming "$INCOMING" --repo "$REPO" "$@" || rc=$?
status retrain_exit "$rc"

# --- 3. publish ----------------------------------------------------------------------------
# What a retrain changes that git keeps. retrain has already run `dvc add` on data/raw/real
# and data/quarantine (the .gitignore files are DVC's). retrain.lock and journal.json stay
# out: they belong to this machine's runs.
PUBLISH_PATHS=(dvc.lock data/raw/real.dvc data/quarantine.dvc data/retrain/last.json
               data/retrain/history reports params.yaml data/.gitignore data/raw/.gitignore)

unpublished_changes() {  # true if git sees changes in PUBLISH_PATHS
    [[ -n "$(git status --porcelain -- "${PUBLISH_PATHS[@]}")" ]]
}

publish() {
    local existing=() p
    for p in "${PUBLISH_PATHS[@]}"; do
        if [[ -e "$p" ]]; then existing+=("$p"); fi
    done
    git add -- "${existing[@]}"

    log "dvc push"
    dvc push --quiet          # data first: the commit below must never name missing data

    if git diff --cached --quiet; then
        log "nothing to commit"
        return 0
    fi
    local what
    case "$rc" in
        0) what="new champion" ;;
        4) what="champion kept" ;;
        *) what="quarantine only, nothing to train on" ;;
    esac
    git commit --quiet -m "Retrain $(date -u +%Y-%m-%d): $what (hexfdi retrain exit $rc)"

    log "git push $GIT_REMOTE HEAD:$GIT_BRANCH"
    if ! git push --quiet "$GIT_REMOTE" "HEAD:$GIT_BRANCH"; then
        # Someone pushed meanwhile: replay our commit on theirs once (dvc.lock conflicts stop here).
        log "push rejected; rebasing on $GIT_REMOTE/$GIT_BRANCH and retrying once"
        git pull --rebase --quiet "$GIT_REMOTE" "$GIT_BRANCH" \
            || die 1 "rebase failed: resolve in $REPO, then git push (the data is already pushed)"
        git push --quiet "$GIT_REMOTE" "HEAD:$GIT_BRANCH" || die 1 "git push failed (the data is already pushed)"
    fi
}

case "$rc" in
    0 | 4)
        if ((dry_run)); then
            log "dry run: nothing committed or pushed"
            status published no
            exit 0
        fi
        publish
        status published yes
        log "done: $([[ $rc == 0 ]] && echo 'retrained, promoted' || echo 'retrained, not promoted')"
        exit "$rc"
        ;;
    3)
        # Nothing to train on. But when every new file was a duplicate or invalid, retrain has
        # moved them to data/quarantine and run `dvc add` on it: publish that, or it would stay
        # on this machine only.
        if ((dry_run == 0)) && unpublished_changes; then
            publish
            status published yes
            log "done: nothing to train on; the quarantined files are published"
        else
            status published no
        fi
        exit 0
        ;;
    5)
        status published no
        log "another hexfdi retrain is running; skipped"
        exit 0
        ;;
    6)
        # Not a wedge (retrain moves DVC's stale locks aside itself): a live dvc process that is not
        # a retrain's works in this checkout. Someone should know, so this is not a silent skip.
        status published no
        die 6 "a dvc process that is not a retrain's is running in $REPO; nothing done (see its message above)"
        ;;
    *)
        status published no
        die "$rc" "hexfdi retrain failed (exit $rc); see its output above and data/retrain/"
        ;;
esac
