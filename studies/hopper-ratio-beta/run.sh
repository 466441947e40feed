#!/usr/bin/env bash
# The runs of studies/hopper-ratio-beta/PLAN.md, in the plan's queue order, two at a time (one per core,
# one torch thread each), into the database named by $1; each run is stressed as it ends (one stress at a
# time, under a lock).  Completed runs are skipped and interrupted ones resume, so re-running resumes the
# study.  Stop it with `kill -TERM -- -PGID`: every run in flight is marked KILLED.
set -euo pipefail
db=${1:?usage: run.sh DB_URL [LANES]}
lanes=${2:-2}  # runs at a time (1 when another study shares the cores)
cd "$(dirname "$0")/../.."
here=studies/hopper-ratio-beta
lock=${TMPDIR:-/tmp}/bcpo-hopper-ratio-beta.lock
common="--env hopper --steps 60000 --seeds 1 --workers 1 --threads 1 --tag study=hopper-ratio-beta --db $db"
jobs=()
add() {  # add ALGO SEED [extra train options]
  local algo=$1 seed=$2; shift 2
  jobs+=("bcpo train --algo $algo --seed-start $seed $common $* && \
flock $lock bcpo stress --kappa 0.1:5.0 --env hopper --tag study=hopper-ratio-beta --db $db")
}
for s in 0 1 2; do add bcpo $s --config $here/arm-a-ratio-20.toml --tag arm=hopper-ratio-20; done
for s in 3 4 5; do add bcpo $s --config $here/arm-b-main.toml; done
for s in 3 4 5; do add bcpo $s --config $here/arm-c-beta-over-run.toml --tag arm=beta-over-run; done
for s in 3 4 5; do add bcpo $s --config $here/arm-a-ratio-20.toml --tag arm=hopper-ratio-20; done
for s in 3 4 5; do add dr $s; done
for s in 3 4 5; do add sac $s; done
printf '%s\n' "${jobs[@]}" | xargs -P "$lanes" -I{} sh -c '{} > /dev/null'
