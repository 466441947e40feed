#!/usr/bin/env bash
# Mutation testing of the numerical core with mutmut (the modules and tests of [tool.mutmut] in
# pyproject.toml; docs/testing.md).  Not part of the default test run or CI: a full run takes hours.
#
#   bash scripts/mutation.sh                 # every module of the core, one after another
#   bash scripts/mutation.sh buffer sac      # only these (names under bcpo_cli, e.g. algos.dr)
#   JOBS=2 bash scripts/mutation.sh          # mutants tested in parallel (default 1: one core)
#   AGAIN=1 bash scripts/mutation.sh sac     # every mutant tested again, those with a verdict too
#
# Resumable: mutmut keeps each mutant's result under mutants/, and each module's run tests only its
# mutants without one (scripts/mutmut_unchecked.py; `mutmut run PATTERN` alone re-tests them all), so an
# interrupted run (Ctrl-C, a closed session) continues where it stopped.  mutmut un-checks what a change
# makes stale: the mutants of a function whose code changed, and of the functions a changed test reaches.
# Run it in the background with `nohup bash scripts/mutation.sh > mutation.log 2>&1 &`.  Ends with a summary
# per module: generated / killed / survived / timeout / no tests / not checked / score / time, and writes it
# to mutants/summary.txt.  A mutant listed in docs/testing.md as equivalent (it computes the same thing) is
# counted apart, not as a survivor.  A test changed during a run un-checks the mutants it reaches in the
# modules already done: run the script again to re-check them.
#
#   bash scripts/mutation.sh --save FILE     # every mutant's verdict and the test map, in one small file
#   bash scripts/mutation.sh --restore FILE  # ... put back in a fresh clone: the run continues from there
#
# A saved state keeps each verdict only while the function it mutates (and the tests that reach it) are
# unchanged: mutmut keys verdicts by each function's content hash and re-tests the rest.
set -euo pipefail
cd "$(dirname "$0")/.."
case "${1:-}" in
  --save)
    file=$(realpath -m "${2:?usage: mutation.sh --save FILE}")
    (cd mutants && find . -name '*.meta' -print0 | tar --null -czf "$file" -T - \
      mutmut-stats.json $( [ -f times.txt ] && echo times.txt ))
    echo "saved $(tar -tzf "$file" | wc -l) files to $file"
    exit 0 ;;
  --restore)
    file=$(realpath "${2:?usage: mutation.sh --restore FILE}")
    mkdir -p mutants && tar -xzf "$file" -C mutants
    echo "restored $(tar -tzf "$file" | wc -l) files from $file"
    exit 0 ;;
esac
command -v mutmut > /dev/null || { echo "mutmut is not installed: pip install 'mutmut>=3.2,<4'" >&2; exit 2; }
modules=("$@")
if [ ${#modules[@]} -eq 0 ]; then
  modules=(sac fastsac ib fastib encoders buffer training algos envs.mujoco_mass)
fi
mkdir -p mutants
for m in "${modules[@]}"; do
  echo "== bcpo_cli.$m: $(date -u +%H:%M:%S)"
  # mutmut's progress line goes to mutants/run-MODULE.log (`tail -c 200` it to watch); results are read below
  t0=$(date +%s)
  if [ -n "${AGAIN:-}" ]; then run=(mutmut run); else run=(python scripts/mutmut_unchecked.py); fi
  "${run[@]}" --max-children "${JOBS:-1}" "bcpo_cli.$m*" > "mutants/run-$m.log" 2>&1 || true
  grep -a 'have no verdict yet' "mutants/run-$m.log" || true
  echo "$m $(( $(date +%s) - t0 ))" >> mutants/times.txt  # the summary's time column
  tr '\r' '\n' < "mutants/run-$m.log" | grep -E '[0-9]+/[0-9]+ ' | tail -n 1 || true
done
python scripts/mutation_summary.py "${modules[@]}" | tee mutants/summary.txt
