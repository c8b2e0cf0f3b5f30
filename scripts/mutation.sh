#!/usr/bin/env bash
# Mutation testing of the loop's core modules with mutmut 3 (pip install -e '.[mutation]').
#
#   scripts/mutation.sh                 # every module below, then the total score
#   scripts/mutation.sh metrics rules   # only those modules
#   JOBS=4 scripts/mutation.sh          # parallel mutant runs (default 2)
#   MUTATION_WORKDIR=/tmp/mut scripts/mutation.sh   # keep the scratch copies there (default: a temp dir)
#   SURVIVORS_ONLY=1 MUTATION_WORKDIR=/tmp/mut scripts/mutation.sh metrics
#                                       # re-run only the survivors there against the current tests
#
# Each module runs in a scratch copy of src/, tests/ and pyproject.toml (mutmut writes a mutants/
# folder next to pyproject.toml; the working tree is never touched), with its own short test
# selection, so one module's run costs minutes, not the suite's quarter hour. The score is
# killed / (killed + survived + no tests); timeouts and crashes count as killed (the
# suite fails), "suspicious" and "skipped" ones are reported apart. docs/testing.md lists the survivors judged
# equivalent. Survivors of a module: cd "$MUTATION_WORKDIR/<module>" && mutmut results, then
# mutmut show <name>.
set -euo pipefail

ROOT="${MUTATION_ROOT:-$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)}"
WORK="${MUTATION_WORKDIR:-$(mktemp -d "${TMPDIR:-/tmp}/trace-forecast-mutation.XXXXXX")}"
JOBS="${JOBS:-2}"
PY="${PYTHON:-python}"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 NUMBA_NUM_THREADS=1
# The mutants must be what the tests import: no PYTHONPATH to the working tree's src/.
unset PYTHONPATH

# Per module: the files mutated, the tests run against them, extra pytest arguments (slow tests
# that add no kills over the selection are deselected: every mutant pays for them).
declare -A FILES TESTS EXTRA
FILES[core]="src/trace_forecast/core.py"
TESTS[core]="tests/test_mutants_core.py tests/test_reasoning_strategies.py"
FILES[metrics]="src/trace_forecast/evaluate/metrics.py"
TESTS[metrics]="tests/test_evaluate_metrics.py tests/test_props_metrics.py tests/test_mutants_metrics.py tests/test_loop_score.py"
EXTRA[metrics]="--deselect tests/test_evaluate_metrics.py::test_dense_buckets_far_queries_and_random_bundles_match_brute_force"
FILES[rules]="src/trace_forecast/world/rules.py"
TESTS[rules]="tests/test_world_rules.py tests/test_world_colreg_horizon.py tests/test_mutants_rules.py"
FILES[reasoning]="src/trace_forecast/reasoning/*.py"
TESTS[reasoning]="tests/test_reasoning_strategies.py tests/test_loop_strategies.py tests/test_props_selection.py tests/test_mutants_reasoning.py tests/test_seams_inputs.py tests/test_trace_selection.py tests/test_trace_randcf.py tests/test_retime.py tests/test_tree_explore.py"
# TRACE's re-timing alone (a subset of reasoning: a quick run after a change there).
FILES[retime]="src/trace_forecast/reasoning/_retime.py"
TESTS[retime]="tests/test_retime.py"
# TRACE's tree exploration alone.
FILES[tree]="src/trace_forecast/reasoning/_tree_explore.py"
TESTS[tree]="tests/test_tree_explore.py"
FILES[episode]="src/trace_forecast/bench/episode.py"
TESTS[episode]="tests/test_loop_score.py tests/test_bench_curve.py tests/test_seams_inputs.py tests/test_mutants_episode.py"
# The real-stage bench run (13 s, paid by every mutant it covers) kills nothing the fake-toolkit tests miss
# (episode's 5 survivors are equivalent, docs/testing.md).
EXTRA[episode]="--deselect tests/test_bench_curve.py::test_short_bench_stores_the_curve"
ORDER=(core metrics rules reasoning episode)

modules=("$@")
[ ${#modules[@]} -eq 0 ] && modules=("${ORDER[@]}")
for m in "${modules[@]}"; do
  [ -n "${FILES[$m]:-}" ] || { echo "unknown module '$m'; choose from: ${ORDER[*]}" >&2; exit 2; }
done
"$PY" -c "import mutmut" 2>/dev/null || {
  echo "mutmut is not installed: pip install -e '.[mutation]'" >&2
  exit 2
}

echo "mutation testing at $(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null || echo '?')" \
  "($(git -C "$ROOT" status --porcelain 2>/dev/null | wc -l) changed paths), $(date -u +%FT%TZ)"
mkdir -p "$WORK"
echo "scratch copies in $WORK"
summary="$WORK/summary.$$.tsv"
: >"$summary"
for m in "${modules[@]}"; do
  dir="$WORK/$m"
  mkdir -p "$dir"
  rerun=()
  only_survivors=0
  if [ "${SURVIVORS_ONLY:-0}" = 1 ] && [ -f "$dir/status.txt" ]; then
    only_survivors=1
    # Re-run only the previous run's survivors against the current tests (the mutated source
    # stays the snapshot of that run): after adding tests for them. mutmut forgets the other
    # verdicts when its config changes, so they are kept from status.txt.
    mapfile -t rerun < <(awk -F': ' '$2 == "survived" || $2 == "no tests" {gsub(/^ +/, "", $1); print $1}' "$dir/status.txt")
    cp "$dir/status.txt" "$dir/status.before.txt"
    rm -rf "$dir/tests"
    cp -r "$ROOT/tests" "$ROOT/pyproject.toml" "$dir/"
    echo "== $m: re-running ${#rerun[@]} survivors of the run in $dir"
  else
    # A fresh copy each run: mutmut keeps results per source file and would reuse stale ones.
    rm -rf "$dir/src" "$dir/tests" "$dir/mutants" "$dir/status.txt" "$dir/status.before.txt"
    cp -r "$ROOT/src" "$ROOT/tests" "$ROOT/pyproject.toml" "$dir/"
  fi
  find "$dir/tests" -name __pycache__ -prune -exec rm -rf {} + -o -name .hypothesis -prune -exec rm -rf {} +
  tests=()
  for t in ${TESTS[$m]}; do [ -f "$dir/$t" ] && tests+=("$t"); done
  # This module's files and tests replace the repository-wide ones of [tool.mutmut].
  "$PY" - "$dir/pyproject.toml" "${FILES[$m]}" "${EXTRA[$m]:-}" "${tests[@]}" <<'PY'
import json, re, sys, tomllib
path, only, extra, tests = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
text = open(path, encoding="utf-8").read()
conf = tomllib.loads(text)["tool"]["mutmut"]
conf["only_mutate"] = [only]
conf["pytest_add_cli_args"] = conf.get("pytest_add_cli_args", []) + extra.split()
conf["pytest_add_cli_args_test_selection"] = tests
body = "\n".join(f"{k} = {json.dumps(v)}" for k, v in conf.items())
text = re.sub(r"(?ms)^\[tool\.mutmut\]\n.*?(?=^\[|\Z)", "", text)
open(path, "w", encoding="utf-8").write(text.rstrip() + "\n\n[tool.mutmut]\n" + body + "\n")
PY
  echo "== $m: ${FILES[$m]} against ${tests[*]}"
  start=$(date +%s)
  if [ "$only_survivors" = 1 ] && [ ${#rerun[@]} -eq 0 ]; then
    :  # nothing survived
  elif ! (cd "$dir" && "$PY" -m mutmut run --max-children "$JOBS" "${rerun[@]}" >"$dir/run.log" 2>&1); then
    echo "mutmut failed for $m; see $dir/run.log" >&2
    tail -20 "$dir/run.log" >&2
    exit 1
  fi
  (cd "$dir" && "$PY" -m mutmut results --all True >"$dir/status.new.txt")
  # One verdict per mutant: the new one where this run checked it, else the one before.
  "$PY" - "$dir" >>"$summary" <<PY
import sys
from pathlib import Path
d = Path(sys.argv[1])
def read(p):
    out = {}
    if p.exists():
        for line in p.read_text().splitlines():
            name, _, status = line.strip().rpartition(": ")
            if name:
                out[name] = status
    return out
status = read(d / "status.before.txt")
status.update({k: v for k, v in read(d / "status.new.txt").items() if v != "not checked"})
(d / "status.txt").write_text("".join(f"{k}: {v}\n" for k, v in sorted(status.items())))
(d / "survivors.txt").write_text(
    "".join(f"{k}: {v}\n" for k, v in sorted(status.items()) if v in ("survived", "no tests"))
)
c = lambda *names: sum(v in names for v in status.values())
# A timeout or a crash (a numba kernel fed a mutated argument) fails the suite: killed.
killed = c("killed", "timeout", "segfault")
survived, no_tests = c("survived"), c("no tests")
other = len(status) - killed - survived - no_tests
print("$m", killed, survived, no_tests, other, killed + survived + no_tests, $(($(date +%s) - start)), sep="\t")
PY
  tail -1 "$summary" | awk -F'\t' '{printf "   killed %d, survived %d, no tests %d, other %d: score %.1f %% (%d s)\n", $2, $3, $4, $5, ($6 ? 100*$2/$6 : 0), $7}'
  sed 's/^/   /' "$dir/survivors.txt"
done
echo "== score per module"
awk -F'\t' '{k+=$2; n+=$6; printf "%-10s %4d / %4d  %5.1f %%\n", $1, $2, $6, ($6 ? 100*$2/$6 : 0)}
  END {printf "%-10s %4d / %4d  %5.1f %%\n", "total", k, n, (n ? 100*k/n : 0)}' "$summary"
