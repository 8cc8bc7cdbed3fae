#!/usr/bin/env bash
# Issue 12, section 2: tune with the default settings on seeds 0-4, one study after the
# other, each resumable (rerun this script to go on after a stop).
#   bash bench/run_seed_studies.sh [SEEDS...]   (default 0 1 2 3 4)
#   ITERATIONS=80 OUT=bench/results/issue12-budget80 bash bench/run_seed_studies.sh
#   METHOD=vanilla ITERATIONS=200 OUT=bench/results/paper-comparison/vanilla \
#     bash bench/run_seed_studies.sh 0 1 2
# (ITERATIONS: the BO budget, default tune's; METHOD, INIT, FIDELITY: tune's --method,
# --init, --fidelity, default tune's; EXTRA: other tune flags; WORKERS: --workers, default 2;
# OUT: where the studies go, default bench/results/issue12-seeds).
# Then: .venv/bin/python bench/seed_table.py OUT/seed*
set -uo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-bench/results/issue12-seeds}
budget=()
[ -n "${ITERATIONS:-}" ] && budget=(--iterations "$ITERATIONS")
[ -n "${INIT:-}" ] && budget+=(--init "$INIT")
[ -n "${METHOD:-}" ] && budget+=(--method "$METHOD")
[ -n "${FIDELITY:-}" ] && budget+=(--fidelity "$FIDELITY")
# EXTRA: more tune flags, split on spaces (e.g. "--nuts-warmup 1024 --nuts-samples 1024")
[ -n "${EXTRA:-}" ] && read -r -a extra <<< "$EXTRA" && budget+=("${extra[@]}")
seeds=("$@")
[ ${#seeds[@]} -eq 0 ] && seeds=(0 1 2 3 4)
for s in "${seeds[@]}"; do
  dir=$out/seed$s
  if [ -f "$dir/result.json" ]; then echo "seed $s: done"; continue; fi
  if [ -f "$dir/study.json" ]; then
    .venv/bin/twin-cosim tune --resume "$dir" --quiet
  else
    .venv/bin/twin-cosim tune --seed "$s" --workers "${WORKERS:-2}" "${budget[@]}" --study "$dir" --quiet
  fi
  echo "seed $s: exit $?"
done
