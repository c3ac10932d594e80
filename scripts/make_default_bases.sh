#!/usr/bin/env bash
# Make the shipped default base policies (bcp_jax/assets/base/{flow,act}) on one GPU:
#   bash scripts/make_default_bases.sh [CONFIG] [extra key=value overrides for both bases]
# 1. collects the scripted-expert demos of every task in each setting of demos.settings, one
#    process per task and setting in parallel (they merge into <demos.dir>/<setting> under a lock;
#    a task already there is skipped);
# 2. trains the flow and the ACT base side by side (they share the GPU) and exports each
#    (jax.export, cpu + cuda) to runs/base_shipped/<kind>/export;
# 3. with INSTALL=1, copies the exports over bcp_jax/assets/base/{flow,act}.
# Logs: runs/base_shipped/*.log. On one H200: 407 s end to end (measured 2026-12-13); on a 2-core CPU, many hours.
set -euo pipefail
cd "$(dirname "$0")/.."
CONFIG=${1:-configs/base_shipped.toml}
shift || true
mkdir -p runs/base_shipped
# (through a file: importing mujoco may print warnings on stdout)
python -c "import envs_mjx; open('runs/base_shipped/tasks.txt', 'w').write(' '.join(envs_mjx.list_tasks()))"
tasks=$(cat runs/base_shipped/tasks.txt)
python - "$CONFIG" "$@" <<'PY'
import sys
from bcp_jax.base.config import load_base_config
open("runs/base_shipped/settings.txt", "w").write(" ".join(load_base_config(sys.argv[1], sys.argv[2:]).demos.settings))
PY
settings=$(cat runs/base_shipped/settings.txt)   # demos.settings of $CONFIG and the overrides
# one process per task and setting share the GPU: no preallocation, each takes what it needs
export XLA_PYTHON_CLIENT_PREALLOCATE=false
pids=()
for s in $settings; do
  for t in $tasks; do
    python train.py demos --config "$CONFIG" "demos.tasks=[\"$t\"]" "demos.settings=[\"$s\"]" "demos.setting_weights=[]" "$@" \
      > "runs/base_shipped/demos_${s}_$t.log" 2>&1 &
    pids+=($!)
  done
done
for p in "${pids[@]}"; do wait "$p" || { echo "demo collection failed: see runs/base_shipped/demos_*.log"; exit 1; }; done
tail -n 2 runs/base_shipped/demos_*.log
# TIME_LIMIT (seconds since each process started): stop with a checkpoint; rerun to resume
limit=(); [ -n "${TIME_LIMIT:-}" ] && limit=(--time-limit "$TIME_LIMIT")
python train.py base --config "$CONFIG" "${limit[@]}" model.kind=flow "$@" > runs/base_shipped/flow.log 2>&1 & flow=$!
python train.py base --config "$CONFIG" "${limit[@]}" model.kind=act "$@" > runs/base_shipped/act.log 2>&1 & act=$!
wait $flow || { echo "flow training failed: runs/base_shipped/flow.log"; tail -n 20 runs/base_shipped/flow.log; exit 1; }
wait $act || { echo "act training failed: runs/base_shipped/act.log"; tail -n 20 runs/base_shipped/act.log; exit 1; }
tail -n 3 runs/base_shipped/flow.log runs/base_shipped/act.log
if [[ ! -f runs/base_shipped/flow/export/manifest.json || ! -f runs/base_shipped/act/export/manifest.json ]] \
   || grep -q "stopped at the time limit" runs/base_shipped/flow.log runs/base_shipped/act.log; then
  echo "training stopped at TIME_LIMIT before the end: rerun to resume (checkpoints in runs/base_shipped/*/checkpoints)"
  exit 3
fi
if [[ "${INSTALL:-0}" == 1 ]]; then
  for k in flow act; do
    rm -rf "bcp_jax/assets/base/$k" && cp -r "runs/base_shipped/$k/export" "bcp_jax/assets/base/$k"
  done
  du -sh bcp_jax/assets/base
fi
