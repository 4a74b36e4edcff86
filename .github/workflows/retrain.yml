# Nightly retrain on the flights uploaded to s3://$BUCKET/incoming/, then publish: dvc push
# (data first), commit dvc.lock, the .dvc files, data/retrain and reports, git push; the
# flights retrain took are moved (server-side, never deleted) to s3://$BUCKET/processed/.
# Set up (deploy/README.md):
#   secrets   AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY  (DVC remote and incoming bucket)
#             DVC_S3_ENDPOINT     optional, S3-compatible storage, e.g. https://minio.example:9000
#             MLFLOW_TRACKING_URI required: the champion lives in the registry, and a runner's
#                                 sqlite store is gone after the job
#   variables HEXFDI_INCOMING_BUCKET (bucket name), AWS_REGION (optional, default us-east-1)
#   the default DVC remote committed in .dvc/config (README.md, Scale-out)
name: retrain

on:
  schedule:
    - cron: "30 2 * * *"          # 02:30 UTC every night
  workflow_dispatch:
    inputs:
      dry_run:
        description: "hexfdi retrain --dry-run: nothing committed, pushed or moved"
        type: boolean
        default: false

permissions:
  contents: write                 # git push of the retrain commit

concurrency:
  group: hexfdi-retrain           # two retrains never overlap; a new one waits
  cancel-in-progress: false       # and a running one is never cancelled

jobs:
  retrain:
    runs-on: ubuntu-latest
    timeout-minutes: 180
    env:
      AWS_ACCESS_KEY_ID: ${{ secrets.AWS_ACCESS_KEY_ID }}
      AWS_SECRET_ACCESS_KEY: ${{ secrets.AWS_SECRET_ACCESS_KEY }}
      AWS_DEFAULT_REGION: ${{ vars.AWS_REGION || 'us-east-1' }}
      S3_ENDPOINT: ${{ secrets.DVC_S3_ENDPOINT }}
      BUCKET: ${{ vars.HEXFDI_INCOMING_BUCKET }}
      MLFLOW_TRACKING_URI: ${{ secrets.MLFLOW_TRACKING_URI }}
      DVC_NO_ANALYTICS: "1"
      MLFLOW_DISABLE_TELEMETRY: "true"
    steps:
      - uses: actions/checkout@v4
        with:
          fetch-depth: 0          # full history: the wrapper commits and pushes

      - name: Check the configuration
        run: |
          if [ -z "$BUCKET" ]; then echo "::error::set the repository variable HEXFDI_INCOMING_BUCKET"; exit 1; fi
          if [ -z "$MLFLOW_TRACKING_URI" ]; then echo "::error::set the secret MLFLOW_TRACKING_URI"; exit 1; fi

      - name: Fetch the incoming flights
        id: fetch
        run: |
          command -v aws >/dev/null || python3 -m pip install --quiet awscli
          ep=()
          if [ -n "$S3_ENDPOINT" ]; then ep=(--endpoint-url "$S3_ENDPOINT"); fi
          echo "INCOMING=$RUNNER_TEMP/incoming" >> "$GITHUB_ENV"
          mkdir -p "$RUNNER_TEMP/incoming"
          aws "${ep[@]}" s3 sync --only-show-errors "s3://$BUCKET/incoming/" "$RUNNER_TEMP/incoming/"
          # What we took; only these keys can be moved to processed/ afterwards.
          (cd "$RUNNER_TEMP/incoming" && find . -type f | sed 's|^\./||' | sort) > "$RUNNER_TEMP/incoming.list"
          n=$(wc -l < "$RUNNER_TEMP/incoming.list")
          echo "files=$n" >> "$GITHUB_OUTPUT"
          echo "$n incoming file(s)"

      - uses: actions/setup-python@v5
        if: steps.fetch.outputs.files != '0'
        with:
          python-version: "3.11"
          cache: pip
          cache-dependency-path: requirements.lock

      - name: make setup, plus the S3 remote support
        if: steps.fetch.outputs.files != '0'
        run: |
          make setup
          # requirements.lock has dvc without the s3 extra: add dvc-s3 for the locked dvc,
          # the lock as constraints so nothing already locked moves.
          dvc_version=$(sed -n 's/^dvc==//p' requirements.lock)
          .venv/bin/python -m pip install --quiet "dvc[s3]==$dvc_version" -c requirements.lock
          .venv/bin/dvc version | grep -i 'supported remotes'

      - name: Configure the DVC remote and git
        if: steps.fetch.outputs.files != '0'
        run: |
          remote=$(.venv/bin/dvc remote default) \
            || { echo "::error::no default DVC remote in .dvc/config (README.md, Scale-out)"; exit 1; }
          .venv/bin/dvc remote modify --local "$remote" access_key_id "$AWS_ACCESS_KEY_ID"
          .venv/bin/dvc remote modify --local "$remote" secret_access_key "$AWS_SECRET_ACCESS_KEY"
          if [ -n "$S3_ENDPOINT" ]; then
            .venv/bin/dvc remote modify --local "$remote" endpointurl "$S3_ENDPOINT"
          fi
          git config user.name "github-actions[bot]"
          git config user.email "41898282+github-actions[bot]@users.noreply.github.com"

      - name: Retrain and publish
        id: retrain
        if: steps.fetch.outputs.files != '0'
        env:
          DRY_RUN: ${{ inputs.dry_run }}
        run: |
          args=()
          if [ "$DRY_RUN" = true ]; then args=(--dry-run); fi
          rc=0
          HEXFDI_STATUS_FILE="$GITHUB_OUTPUT" bash deploy/scripts/retrain-and-push.sh "${args[@]}" || rc=$?
          case "$rc" in
            0) echo "retrain-and-push: exit 0 (promoted, nothing new, or skipped)" >> "$GITHUB_STEP_SUMMARY" ;;
            4) echo "::notice::retrained and published; the champion was kept (not promoted)" ;;
            *) echo "::error::retrain-and-push failed with exit $rc"; exit "$rc" ;;
          esac

      - name: Move the flights retrain took to processed/
        if: steps.retrain.outputs.published == 'yes'
        run: |
          ep=()
          if [ -n "$S3_ENDPOINT" ]; then ep=(--endpoint-url "$S3_ENDPOINT"); fi
          dest="processed/$(date -u +%Y-%m-%d)/$GITHUB_RUN_ID"
          while IFS= read -r key; do
            # Gone from the local copy = moved by retrain into data/raw/real or the quarantine,
            # now in the DVC remote and committed. Anything else stays in incoming/.
            if [ ! -e "$INCOMING/$key" ]; then
              aws "${ep[@]}" s3 mv --only-show-errors "s3://$BUCKET/incoming/$key" "s3://$BUCKET/$dest/$key" < /dev/null
            fi
          done < "$RUNNER_TEMP/incoming.list"

      - uses: actions/upload-artifact@v4
        if: always() && steps.fetch.outputs.files != '0'
        with:
          name: retrain-last-${{ github.run_id }}
          path: data/retrain/last.json
          if-no-files-found: warn
