#!/usr/bin/env bash
# Issue 12, section 2: tune with the default settings and budget on seeds 0-4, one
# study after the other, each resumable (rerun this script to go on after a stop).
#   bash bench/run_seed_studies.sh [SEEDS...]   (default 0 1 2 3 4)
# Studies go to bench/results/issue12-seeds/seedN; then bench/seed_table.py summarises.
set -uo pipefail
cd "$(dirname "$0")/.."
seeds=("$@")
[ ${#seeds[@]} -eq 0 ] && seeds=(0 1 2 3 4)
for s in "${seeds[@]}"; do
  dir=bench/results/issue12-seeds/seed$s
  if [ -f "$dir/result.json" ]; then echo "seed $s: done"; continue; fi
  if [ -f "$dir/study.json" ]; then
    .venv/bin/twin-cosim tune --resume "$dir" --quiet
  else
    .venv/bin/twin-cosim tune --seed "$s" --workers 2 --study "$dir" --quiet
  fi
  echo "seed $s: exit $?"
done
