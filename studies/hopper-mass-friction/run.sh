#!/usr/bin/env bash
# The runs of studies/hopper-mass-friction/PLAN.md into the database $1, LANES ($2, default 2) at a time;
# each lane then stresses what it finished (under a lock).  Completed runs are skipped and interrupted
# ones resume, so re-running resumes.  Stop it with `kill -TERM -- -PGID`.
set -euo pipefail
db=${1:?usage: run.sh DB_URL [LANES]}
lanes=${2:-2}
cd "$(dirname "$0")/../.."
lock=${TMPDIR:-/tmp}/bcpo-hopper-mass-friction.lock
task=tasks/hopper-mass-friction.toml
common="--env $task --steps 30000 --seeds 1 --workers 1 --threads 1 --tag study=hopper-mass-friction --db $db"
jobs=()
for s in 0 1; do
  for algo in bcpo dr; do
    jobs+=("bcpo train --algo $algo --seed-start $s $common && \
flock $lock bcpo stress --env $task --tag study=hopper-mass-friction --db $db")
  done
done
printf '%s\n' "${jobs[@]}" | xargs -P "$lanes" -I{} sh -c '{} > /dev/null'
