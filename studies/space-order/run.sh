#!/usr/bin/env bash
# Issue 21's SPaCE-ordering study: 2 orderings x 3 seeds of SPaCE on CartPole (30k steps), two runs at a
# time (one per core, one torch thread each), into the database named by $1.  Resumes when re-run.
set -euo pipefail
db=${1:?usage: run.sh DB_URL}
cd "$(dirname "$0")/../.."
jobs=()
for o in absolute improvement; do
  # improvement is the default since the study (the reproduction's SPaCE cell); absolute is an arm
  arm=""; [ "$o" = improvement ] || arm="--tag arm=space-$o"
  for s in 0 1 2; do
    jobs+=("bcpo train --algo space --env cartpole --steps 30000 --seed-start $s --seeds 1 --workers 1 \
--threads 1 --config studies/space-order/order-$o.toml --tag study=space-order --tag order=$o $arm --db $db")
  done
done
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} sh -c '{} > /dev/null'
