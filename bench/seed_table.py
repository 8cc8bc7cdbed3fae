"""The seed-robustness table of issue 12, section 2, from finished studies.

    .venv/bin/python bench/seed_table.py [STUDY ...]   (default: bench/results/issue12-seeds/seed*)

Per study: the realistic twin's (the ``high`` fidelity's) average and maximum tracking
error with the default parameters (the reference trial) and with the best trial, the
improvement of each, J, trials, failures and wall time (the time trials ran, over all
the study's sittings: result.json's timing covers the last sitting only); then the worst
and the median improvement over the studies. A study without result.json (not finished)
is listed as such from its stored trials.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

from _entry import run

from twin_cosim.tuning.report import busy_seconds
from twin_cosim.tuning.store import StudyStore


def _row(folder: Path) -> dict | None:
    result = folder / "result.json"
    if not result.exists():
        n = (
            sum(1 for _ in (folder / "trials.jsonl").open())
            if (folder / "trials.jsonl").exists()
            else 0
        )
        print(f"| {folder.name} | not finished ({n} trials stored) |")
        return None
    r = json.loads(result.read_text())
    ref, best = r["reference"]["metrics"], r["best"]["metrics"]
    row = {
        "study": folder.name,
        "fidelity": r["best_fidelity"],
        "J": r["best"]["J"],
        "mean_ref": ref["error_mean_mm"],
        "mean_best": best["error_mean_mm"],
        "max_ref": ref["error_max_mm"],
        "max_best": best["error_max_mm"],
        "trials": r["trials"],
        "failed": r["failed"],
        "wall_min": busy_seconds(StudyStore(folder).trials()) / 60,
    }
    row["gain_mean"] = 1 - row["mean_best"] / row["mean_ref"]
    row["gain_max"] = 1 - row["max_best"] / row["max_ref"]
    print(
        f"| {row['study']} | {row['fidelity']} | {row['J']:.3f} | {row['mean_ref']:.3f} -> "
        f"{row['mean_best']:.3f} | **{100 * row['gain_mean']:.0f}%** | {row['max_ref']:.3f} -> "
        f"{row['max_best']:.3f} | {100 * row['gain_max']:.0f}% | {row['trials']} | "
        f"{row['failed']} | {row['wall_min']:.0f} |"
    )
    return row


def main() -> None:
    folders = [Path(p) for p in sys.argv[1:]] or sorted(
        Path("bench/results/issue12-seeds").glob("seed*")
    )
    print(
        "| study | fidelity | best J | mean error [mm] default -> best | gain | max error [mm] "
        "| gain | trials | failed | wall [min] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    rows = [r for r in map(_row, folders) if r is not None]
    if rows:
        g = [r["gain_mean"] for r in rows]
        m = [r["gain_max"] for r in rows]
        print(
            f"\n{len(rows)} studies: mean-error gain worst {100 * min(g):.0f}%, median "
            f"{100 * statistics.median(g):.0f}%; max-error gain worst {100 * min(m):.0f}%, "
            f"median {100 * statistics.median(m):.0f}%"
        )


if __name__ == "__main__":
    run(main)
