#!/usr/bin/env bash
# Issue 21's replay-gap ablation: BCPO on CartPole with recency = 1.0, seeds 0-2, 30k steps, two at a time
# (one per core, one torch thread each), into the database named by $1.  Resumes when re-run.
set -euo pipefail
db=${1:?usage: run.sh DB_URL}
cd "$(dirname "$0")/../.."
for s in 0 1 2; do
  echo "bcpo train --algo bcpo --env cartpole --steps 30000 --seed-start $s --seeds 1 --workers 1 --threads 1 \
--config studies/replay-gap/recency-1.toml --tag study=replay-gap --tag arm=replay-gap-recency-1 --db $db"
done | xargs -P 2 -I{} sh -c '{} > /dev/null'
