#!/usr/bin/env bash
# Runs the small-profile DAG twice from scratch (fresh clones, no run cache), run a with
# `dvc repro` (stage by stage) and run b with `satavoid repro --jobs 2` (make repro's
# scheduler: independent stages at once), and checks that metrics.json, the blueprints and
# the telemetry contents are identical, that `dvc status` is clean afterwards (dvc.yaml
# and the code agree), and that each stage of run a loaded no satavoid module outside its
# dvc.yaml deps (.ci/modules_probe, .ci/check_deps.py).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
snapshot=$(cd "$root/.." && pwd)/shared/data/celestrak-2024-12-03
smoke_run() {  # one smoke DAG run from a fresh clone into $work/$1
  local run=$1
  git clone -q "$root" "$work/$run"
  cd "$work/$run"
  ln -s "$root/.venv" .venv
  export PATH="$work/$run/.venv/bin:$PATH"
  python pipeline/apply_profile.py params-smoke.yaml --set "tle.snapshot_dir=$snapshot"
  export MLFLOW_TRACKING_URI="sqlite:///$work/$run/mlflow.db"
  if [ "$run" = a ]; then  # each stage records the satavoid modules it loads (check_deps.py)
    mkdir -p "$work/modules"
    export SATAVOID_MODULES_LOG="$work/modules" PYTHONPATH="$root/.ci/modules_probe"
  fi
  t0=$(date +%s)
  if [ "$run" = b ]; then  # the scheduler of `make repro`: independent stages at once
    satavoid repro --jobs 2 --force --no-run-cache
    echo "   run $run: satavoid repro --jobs 2 took $(( $(date +%s) - t0 )) s"
  else
    dvc repro --force --no-run-cache
    echo "   run $run: dvc repro took $(( $(date +%s) - t0 )) s"
  fi
  dvc status
  if ! dvc status --quiet; then echo "FAIL: dvc status not clean after repro"; return 1; fi
}
# the two runs at once (each is mostly one core; separate clones, caches and MLflow stores)
echo "-- smoke runs a and b, concurrently"
runs=(a b)
pids=()
for run in "${runs[@]}"; do
  ( set -euo pipefail; smoke_run "$run" ) > "$work/$run.log" 2>&1 &
  pids+=($!)
done
fail=0
for i in 0 1; do
  run=${runs[$i]}
  if ! wait "${pids[$i]}"; then fail=1; echo "FAIL: smoke run $run failed"; fi
  echo "-- smoke run $run log"; tr '\r' '\n' < "$work/$run.log" | grep -v '^\s*$' | tail -60
done
[ "$fail" = 0 ] || exit 1
# the runs' PATH stayed in their subshells: the checks below use the venv explicitly
export PATH="$root/.venv/bin:$PATH"
cd "$root"
python "$root/.ci/compare_runs.py" "$work/a" "$work/b"

echo "-- every satavoid module each stage loaded in run a is one of its dvc.yaml deps"
python "$root/.ci/check_deps.py" "$work/a" "$work/modules"

echo "-- dvc push from run a, dvc pull into a fresh clone (the default remote works as is)"
(cd "$work/a" && dvc push -q)
git clone -q "$root" "$work/c"
cd "$work/c"
ln -s "$root/.venv" .venv
python pipeline/apply_profile.py params-smoke.yaml --set "tle.snapshot_dir=$snapshot"
# what run a would commit to git beside its `dvc push`: dvc.lock and the cache: false
# outputs (reports/: metrics, tables, figures)
cp "$work/a/dvc.lock" dvc.lock
rm -rf reports && cp -r "$work/a/reports" reports
dvc pull -q
if ! dvc status --quiet; then dvc status; echo "FAIL: dvc status not clean after dvc pull"; exit 1; fi
cmp "$work/a/data/eval/episodes.parquet" "$work/c/data/eval/episodes.parquet"
echo "   pulled outputs equal run a's, dvc status clean"
cd "$root"

echo "-- headline metrics against the recorded smoke baseline (reports/baselines/smoke/)"
python "$root/.ci/compare_baseline.py" "$root/reports/baselines/smoke/headline.json" \
  "$work/a/reports/headline.json"
