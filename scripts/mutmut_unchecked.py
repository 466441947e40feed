"""``mutmut run PATTERN ...`` that tests only the matching mutants without a verdict (scripts/mutation.sh).

mutmut 3 re-tests every mutant a pattern names, killed ones included ("rerun mutant if it's explicitly
mentioned", ``mutmut/__main__.py``), so a module run by pattern (``bcpo_cli.buffer*``) started from
nothing each time it was interrupted.  mutmut already resets the verdicts that a change makes stale -- a
mutated function whose code changed, the functions an edited test reaches (all their verdicts), the
survivors of functions a new test reaches -- so testing only the mutants with no verdict is a resume.
This runs ``mutmut run`` with its mutant list filtered so; after generating the mutants and loading (or
collecting) its test map, as ``mutmut run`` does, it stops at once when nothing is left to test.

    python scripts/mutmut_unchecked.py --max-children 1 'bcpo_cli.buffer*'
"""

from __future__ import annotations

import sys

import mutmut.__main__ as mm


def main(argv: list[str]) -> int:
    collect = getattr(mm, "collect_source_file_mutation_data", None)
    if collect is None:  # another mutmut than 3.x's layout: every named mutant is tested again
        print("mutmut_unchecked: this mutmut has no collect_source_file_mutation_data; re-testing every "
              "mutant the pattern names", file=sys.stderr)
    else:

        def unchecked(*, mutant_names):
            mutants, by_path = collect(mutant_names=mutant_names)
            left = [(m, name, result) for m, name, result in mutants if result is None]
            print(f"    {len(left)} of {len(mutants)} mutants matching {' '.join(mutant_names)} have no "
                  "verdict yet", flush=True)
            if not left:
                raise SystemExit(0)
            return left, by_path

        mm.collect_source_file_mutation_data = unchecked
    return mm.cli(["run", *argv], standalone_mode=False) or 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
