"""``twin-cosim report``: plots and a table from one or more studies.

- ``best_cost.png``: best J so far against trial number, one line per study (methods
  compared on the same axes);
- ``importance.png``: parameter importance, 1 / lengthscale of the study's last surrogate
  (SAAS: the dimensions its sparsity prior keeps);
- ``tracking_error.png``: tracking error over time, default against each study's best,
  re-simulated at the best's fidelity (twin studies) by ``TwinProblem.simulate``, the
  same code that ran the trials;
- ``report.md``: the paper's Table III for these studies — average +- std and maximum
  tracking error, default against tuned, with the improvement.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from tuning.objective import problem_from_description
from tuning.space import NAMES
from tuning.store import StudyStore
from twin.outputs import check_output_file, write_atomic


def load_study(folder: str | Path) -> dict:
    store = StudyStore.open(folder)
    result_path = store.folder / "result.json"
    result = json.loads(result_path.read_text()) if result_path.exists() else None
    return {
        "folder": store.folder,
        "settings": store.settings(),
        "trials": store.trials(),
        "result": result,
    }


def best_so_far(trials: list[dict], fidelity: str) -> tuple[np.ndarray, np.ndarray]:
    idx, best, cur = [], [], np.inf
    for t in trials:
        if t["fidelity"] != fidelity:
            continue
        cur = min(cur, t["J"])
        idx.append(t["index"])
        best.append(cur)
    return np.array(idx), np.array(best)


def _label(study: dict) -> str:
    s = study["settings"]
    return f"{s['method']} (seed {s['seed']})"


def save_figure(fig, path: Path) -> None:
    """A PNG written whole (no temporary file left behind on failure)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_atomic(path, buf.getvalue(), "report file")


def check_report_folder(out: str | Path) -> Path:
    """A folder the report's files can be written in: InputError in one line if not."""
    out = Path(out)
    for name in ("report.md", "best_cost.png"):
        check_output_file(out / name, "report file")
    return out


def make_report(folders: list[str | Path], out: str | Path, runs: bool = True) -> Path:
    studies = [load_study(f) for f in folders]
    out = check_report_folder(out)

    fig, ax = plt.subplots(figsize=(7, 4))
    for st in studies:
        fids = sorted({t["fidelity"] for t in st["trials"]}, key=["low", "high"].index)
        for f in fids:
            i, b = best_so_far(st["trials"], f)
            ax.step(i, b, where="post", label=f"{_label(st)} [{f}]")
    ax.set_xlabel("trial")
    ax.set_ylabel("best J so far (default = 1)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / "best_cost.png")

    with_ls = [st for st in studies if st["result"] and st["result"].get("lengthscales")]
    if with_ls:
        fig, ax = plt.subplots(figsize=(8, 3.6))
        width = 0.8 / len(with_ls)
        for k, st in enumerate(with_ls):
            ls = np.array(st["result"]["lengthscales"])
            names = list(NAMES[: len(ls)]) + (["fidelity"] if len(ls) > len(NAMES) else [])
            names = names[: len(ls)] if len(names) >= len(ls) else [f"x{i}" for i in range(len(ls))]
            ax.bar(np.arange(len(ls)) + k * width, 1.0 / ls, width, label=_label(st))
        ax.set_xticks(np.arange(len(ls)) + 0.4 - width / 2, names, rotation=45, ha="right")
        ax.set_ylabel("importance (1 / lengthscale)")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
        fig.tight_layout()
        save_figure(fig, out / "importance.png")

    rows = _table_rows(studies)
    lines = [
        "| Method | Fidelity | Avg error (mm) | Max error (mm) | J "
        "| Avg improvement | Max improvement |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['fidelity']} | {_fmt(r['mean'])} +- {_fmt(r['std'])} | "
            f"{_fmt(r['max'])} | {r['J']:.4f} | {r['imp_mean']} | {r['imp_max']} |"
        )
    text = "# Tuning report\n\n" + "\n".join(lines) + "\n"
    text += "\n![best cost](best_cost.png)\n"
    if with_ls:
        text += "\n![importance](importance.png)\n"
    if runs and any(st["settings"]["problem"]["kind"] == "twin" for st in studies):
        _plot_tracking(studies, out)
        text += "\n![tracking error](tracking_error.png)\n"
    write_atomic(out / "report.md", text, "report file")
    return out / "report.md"


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def _table_rows(studies: list[dict]) -> list[dict]:
    rows = []
    ref_done = set()
    for st in studies:
        res = st["result"] or {}
        best, ref = res.get("best"), res.get("reference")
        if ref is not None and ref["fidelity"] not in ref_done:
            ref_done.add(ref["fidelity"])
            rows.append(_row("default", ref, None))
        if best is not None:
            rows.append(_row(_label(st), best, ref))
    return rows


def _row(name: str, t: dict, ref: dict | None) -> dict:
    m = t["metrics"]

    def imp(key: str) -> str:
        if ref is None or m.get(key) is None or not ref["metrics"].get(key):
            return "-"
        return f"{100.0 * (1.0 - m[key] / ref['metrics'][key]):+.1f}%"

    return {
        "name": name,
        "fidelity": t["fidelity"],
        "J": t["J"],
        "mean": m.get("error_mean_mm"),
        "std": m.get("error_std_mm"),
        "max": m.get("error_max_mm"),
        "imp_mean": imp("error_mean_mm"),
        "imp_max": imp("error_max_mm"),
    }


def _plot_tracking(studies: list[dict], out: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.6))
    plotted_default = False
    for st in studies:
        best = (st["result"] or {}).get("best")
        if best is None or st["settings"]["problem"]["kind"] != "twin":
            continue
        problem = problem_from_description(st["settings"]["problem"])
        runs = [("tuned: " + _label(st), problem.space.params(np.array(best["x"])))]
        if not plotted_default:
            runs.insert(0, ("default", problem.task.params))
            plotted_default = True
        for name, params in runs:
            r = problem.simulate(params, best["fidelity"])
            t = r.timeseries[:, r.columns.index("t")]
            ax.plot(t, r.error * 1e3, lw=0.8, label=f"{name}: {r.error.mean() * 1e3:.2f} mm")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tracking error [mm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / "tracking_error.png")
