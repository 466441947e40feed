#!/usr/bin/env bash
# Issue 21's encoder-ratio study: 4 ratios x 3 seeds of BCPO on CartPole (30k steps), two runs at a time
# (one per core, one torch thread each), into the database named by $1.  Resumes when re-run.
set -euo pipefail
db=${1:?usage: run.sh DB_URL}
cd "$(dirname "$0")/../.."
jobs=()
for r in 5 10 20 2; do
  # ratio 5 is the default (the reproduction's BCPO CartPole cell); the others are comparison arms, so
  # the main tables keep one configuration per seed (reports.data.Selection)
  arm=""; [ "$r" = 5 ] || arm="--tag arm=enc-ratio-$r"
  for s in 0 1 2; do
    jobs+=("bcpo train --algo bcpo --env cartpole --steps 30000 --seed-start $s --seeds 1 --workers 1 \
--threads 1 --config studies/enc-ratio/ratio-$r.toml --tag study=enc-ratio $arm --db $db")
  done
done
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} sh -c '{} > /dev/null'
