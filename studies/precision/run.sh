#!/usr/bin/env bash
# The runs of studies/precision/PLAN.md in its queue order (each seed's fp32 and medium runs side by
# side), two at a time, one torch thread each, into the database named by $1.  Completed runs are skipped
# and interrupted ones resume, so re-running resumes the study.  Stop it with `kill -TERM -- -PGID`.
set -euo pipefail
db=${1:?usage: run.sh DB_URL}
lanes=${2:-2}
cd "$(dirname "$0")/../.."
common="--seeds 1 --workers 1 --threads 1 --tag study=precision --db $db"
jobs=()
for cell in "dr hopper 60000" "dr cartpole 30000" "bcpo cartpole 30000"; do
  set -- $cell
  for s in 0 1 2 3 4; do
    for mode in fp32 medium; do
      jobs+=("bcpo train --algo $1 --env $2 --steps $3 --seed-start $s --precision $mode $common")
    done
  done
done
printf '%s\n' "${jobs[@]}" | xargs -P "$lanes" -I{} sh -c '{} > /dev/null'
