"""``twin-cosim report``: plots and a table from one or more studies.

- ``best_cost.png``: best J so far against trial number, one colour per study, its
  final fidelity solid and its cheap one dashed (methods compared on the same axes);
- ``importance.png``: parameter importance, 1 / lengthscale of the study's last surrogate
  (SAAS: the dimensions its sparsity prior keeps);
- ``tracking_error.png``: tracking error over time, default against each study's best,
  re-simulated at the best's fidelity (twin studies) by ``TwinProblem.simulate``, the
  same code that ran the trials;
- ``methods.png`` and a "Methods" table, when a method ran on several seeds: the best
  J so far at the final fidelity against trial number, the median over seeds and a band
  from the best to the worst seed per method; mean, spread and worst seed of best J,
  both errors, the trials to reach 95% of the final improvement and the wall time;
- ``report.md``: the paper's Table III for these studies — average +- std and maximum
  tracking error, default against tuned, with the improvement.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from twin_cosim.tuning.objective import problem_from_description
from twin_cosim.tuning.space import NAMES
from twin_cosim.tuning.store import StudyError, StudyStore
from twin_cosim.twin.outputs import check_output_file, write_atomic


def load_study(folder: str | Path) -> dict:
    store = StudyStore.open(folder)
    result_path = store.folder / "result.json"
    result = json.loads(result_path.read_text()) if result_path.exists() else None
    return {
        "folder": store.folder,
        "settings": store.settings(),
        "trials": store.trials(),  # an archived study's trials.jsonl.gz alike
        "result": result,
        "archived": store.archived,
    }


def check_settings(study: dict) -> None:
    """StudyError in one line for a study.json that lacks a setting the report reads or
    holds a wrong one (checked as ``--resume`` checks them)."""
    from twin_cosim.tuning.api import stored_settings
    from twin_cosim.twin.outcome import InputError

    try:
        stored_settings(study["settings"])
    except InputError as e:
        raise StudyError(f"study {str(study['folder'])!r} is corrupt: study.json: {e}") from None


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
    return f"{method_label(s)} (seed {s['seed']})"


def method_label(settings: dict) -> str:
    """The method with what distinguishes its runs (NUTS settings for the fully Bayesian
    ones, the budget, the fidelities, the problem's constraints and twins): the group a
    study's seed belongs to."""
    m = settings["method"]
    if m in ("saasbo", "ax-saasbo"):
        nuts = (settings[k] for k in ("nuts_warmup", "nuts_samples", "nuts_thinning"))
        m += " NUTS " + "/".join(map(str, nuts))
    label = f"{m}, {settings['n_init']}+{settings['iterations']}, {settings['fidelity']}"
    problem = settings.get("problem") or {}
    if problem.get("constraints"):
        label += ", constrained"
    if problem.get("uncertainty"):
        label += f", uncertainty (CVaR {problem['uncertainty']['alpha']:g})"
    if (problem.get("robust") or {}).get("twins"):
        label += f", --robust {problem['robust']['twins']}"
    return label


def final_fidelity(study: dict) -> str:
    """The fidelity the study's best is reported at (the last one it ran)."""
    res = study["result"] or {}
    return res.get("best_fidelity") or study["trials"][-1]["fidelity"]


def trials_to_fraction(idx: np.ndarray, best: np.ndarray, fraction: float = 0.95) -> int | None:
    """The first trial at which the best J so far holds ``fraction`` of the final
    improvement over the defaults (J = 1); None if there is none."""
    gain = 1.0 - float(best[-1]) if len(best) else 0.0
    if gain <= 0.0:
        return None
    reached = np.nonzero(1.0 - best >= fraction * gain - 1e-12)[0]
    return int(idx[reached[0]])


# entries kept inside a 7 x 4 in axes: six long method labels covered the seed bands
LEGEND_INSIDE = 4


def add_legend(ax) -> None:
    """The legend inside the axes when it is short; beside them, in columns of up to 20
    entries, when it is not (a report of 16 studies had its curves hidden behind theirs)."""
    n = len(ax.get_legend_handles_labels()[1])
    if n == 0:
        return  # nothing labelled (a store without trials at its final fidelity)
    if n <= LEGEND_INSIDE:
        ax.legend(fontsize=8)
    else:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), ncol=-(-n // 20))


def save_figure(fig, path: Path) -> None:
    """A PNG written whole (no temporary file left behind on failure), the legend
    beside the axes included."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    write_atomic(path, buf.getvalue(), "report file")


def check_report_folder(out: str | Path) -> Path:
    """A folder the report's files can be written in: InputError in one line if not."""
    out = Path(out)
    for name in ("report.md", "best_cost.png"):
        check_output_file(out / name, "report file")
    return out


def check_distinct(folders: list[str | Path]) -> None:
    """StudyError for a study given twice (under any spelling of its path): it would be
    counted as two seeds of its method ("seeds 0,0")."""
    seen: dict[Path, str] = {}
    for f in folders:
        key = Path(f).resolve()
        if key in seen:
            same = "" if seen[key] == str(f) else f" (as {seen[key]!r} and {str(f)!r})"
            raise StudyError(f"study {str(f)!r} is given twice{same}; give each study once")
        seen[key] = str(f)


def study_best(study: dict) -> tuple[dict | None, dict | None]:
    """(best trial, reference trial) at the study's final fidelity: result.json's for a
    study that finished, else the best so far among its trials (a study stopped, killed
    or still running); None where there is none."""
    res = study["result"]
    if res is not None:
        return res.get("best"), res.get("reference")
    f = final_fidelity(study)
    ok = [t for t in study["trials"] if t["fidelity"] == f and t["status"] == "ok"]
    ref = next((t for t in ok if t["key"] == f"reference:{f}"), None)
    return (min(ok, key=lambda t: t["J"]) if ok else None), ref


def unfinished_notes(studies: list[dict]) -> list[str]:
    """One line per study the report cannot show whole: no trials, no finished trial at
    its fidelity, or no result.json (stopped, killed or running: its best so far)."""
    notes = []
    for st in studies:
        name, resume = str(st["folder"]), f"tune --resume {st['folder']}"
        if st.get("archived"):  # resume refuses the archive: say the step before it
            resume = f"gunzip {st['folder'] / 'trials.jsonl.gz'}, then {resume}"
        if not st["trials"]:
            notes.append(f"study {name!r} has no trials yet: not in the report ({resume})")
        elif study_best(st)[0] is None:
            f = final_fidelity(st)
            notes.append(
                f"study {name!r} has no finished trial at its {f} fidelity yet: not in the "
                f"table ({resume})"
            )
        elif st["result"] is None:
            notes.append(
                f"study {name!r} is unfinished (no result.json): its row is its best trial "
                f"so far ({resume})"
            )
    return notes


def make_report(folders: list[str | Path], out: str | Path, runs: bool = True) -> Path:
    """report.md and the plots of these studies in ``out``. A study given twice is
    refused; unfinished studies are reported as far as they ran, with a note each in
    report.md; StudyError (exit 2) when none has a finished trial to report."""
    check_distinct(folders)
    studies = [load_study(f) for f in folders]
    for st in studies:  # before any file is written
        check_settings(st)
    notes = unfinished_notes(studies)
    studies = [st for st in studies if st["trials"]]
    if not any(study_best(st)[0] is not None for st in studies):
        given = ", ".join(repr(str(f)) for f in folders)
        has, its = ("has", "its") if len(folders) == 1 else ("have", "their")
        raise StudyError(
            f"nothing to report: {given} {has} no finished trial at {its} fidelity yet; "
            "run or resume (tune --resume STUDY), then report"
        )
    out = check_report_folder(out)

    fig, ax = plt.subplots(figsize=(7, 4))
    several = False  # any study at more than one fidelity: the title says what dashes are
    for st in studies:
        # one colour and one legend entry per study; its cheap fidelity dashed. In the
        # order the study ran them (any names: --fidelity ideal too)
        fids = list(dict.fromkeys(t["fidelity"] for t in st["trials"]))
        several = several or len(fids) > 1
        color, final = None, final_fidelity(st)
        for f in fids:
            i, b = best_so_far(st["trials"], f)
            (line,) = ax.step(
                i, b, where="post", color=color, ls="-" if f == final else "--",
                lw=1.2 if f == final else 0.8,
                label=f"{_label(st)} [{'/'.join(fids)}]" if f == final else None,
            )  # fmt: skip
            color = line.get_color()
    ax.set_xlabel("trial")
    ax.set_ylabel("best J so far (default = 1)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    if several:
        ax.set_title("solid: the final fidelity; dashed: the cheap one", fontsize=9)
    add_legend(ax)
    fig.tight_layout()
    save_figure(fig, out / "best_cost.png")

    groups = _method_groups(studies)
    compare = any(len(g) > 1 for g in groups.values())  # a method on several seeds
    if compare:
        _plot_methods(groups, out / "methods.png")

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
        add_legend(ax)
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
    text = "# Tuning report\n\n"
    if notes:
        text += "".join(f"> Note: {n}\n" for n in notes) + "\n"
    text += "\n".join(lines) + "\n"
    text += "\n![best cost](best_cost.png)\n"
    if compare:
        text += "\n## Methods\n\n" + methods_table(groups) + "\n![methods](methods.png)\n"
    if with_ls:
        text += "\n![importance](importance.png)\n"
    if runs and any(st["settings"]["problem"]["kind"] == "twin" for st in studies):
        _plot_tracking(studies, out)
        text += "\n![tracking error](tracking_error.png)\n"
    write_atomic(out / "report.md", text, "report file")
    return out / "report.md"


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def _method_groups(studies: list[dict]) -> dict[str, list[dict]]:
    groups: dict[str, list[dict]] = {}
    for st in studies:
        groups.setdefault(method_label(st["settings"]), []).append(st)
    return groups


def _spread(values: list[float], digits: int = 3) -> str:
    v = [x for x in values if x is not None]
    if not v:
        return "-"
    sd = f" +- {np.std(v, ddof=1):.{digits}f}" if len(v) > 1 else ""
    return f"{np.mean(v):.{digits}f}{sd}"


def method_rows(groups: dict[str, list[dict]]) -> list[dict]:
    """Per method, over its studies (seeds): best J (at the final fidelity), both errors of
    each best over the whole task (the final fidelity's, or the re-run's of a study that
    ended on part of it), trials to 95% of the final improvement, wall time
    (``busy_seconds``) and the trials' own time summed over workers (``trial_seconds``):
    the twin's cost, which does not depend on the number of workers, where the wall time
    does."""
    rows = []
    for name, sts in groups.items():
        J, mean, mx, to95, wall, core = [], [], [], [], [], []
        for st in sts:
            res = st["result"] or {}
            i, b = best_so_far(st["trials"], final_fidelity(st))
            J.append(float(b[-1]) if len(b) else None)
            # a study that ended on part of the task re-ran its best over all of it
            full = (res.get("full_task") or {}).get("best")
            m = full or (res.get("best") or {}).get("metrics", {})
            mean.append(m.get("error_mean_mm"))
            mx.append(m.get("error_max_mm"))
            to95.append(trials_to_fraction(i, b))
            wall.append(busy_seconds(st["trials"]) / 60.0)
            core.append(trial_seconds(st["trials"]) / 60.0)
        rows.append(
            {
                "method": name,
                "seeds": sorted(st["settings"]["seed"] for st in sts),
                "J": J,
                "error_mean_mm": mean,
                "error_max_mm": mx,
                "to95": to95,
                "wall_min": wall,
                "trial_core_min": core,
                "workers": [st["settings"]["workers"] for st in sts],
            }
        )
    return rows


def busy_seconds(trials: list[dict]) -> float:
    """The wall time during which at least one trial ran: a study's wall time over all
    its sittings, without the pauses between them (result.json's timing covers the last
    sitting only)."""
    spans = sorted((t["started"], t["finished"]) for t in trials if "finished" in t)
    total, end = 0.0, -math.inf
    for a, b in spans:
        if b > end:
            total += b - max(a, end)
            end = b
    return total


def trial_seconds(trials: list[dict]) -> float:
    """The time the twin took to simulate the trials, summed over workers (two workers
    busy for a minute: two minutes; each trial's own ``wall``, not its span in the store,
    which also holds the proposal made while it ran): the simulation's cost of a study,
    apart from the surrogate's and from how many workers shared it."""
    return sum(float(t["metrics"].get("wall") or 0.0) for t in trials if "metrics" in t)


def methods_table(groups: dict[str, list[dict]]) -> str:
    lines = [
        "| method | seeds | best J mean +- sd | worst J | avg error mm (whole task) | max error mm "
        "| trials to 95% median (worst) | workers | wall min | simulation core min |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in method_rows(groups):
        J = [j for j in r["J"] if j is not None]
        t95 = [t for t in r["to95"] if t is not None]
        t95_text = f"{int(np.median(t95))} ({max(t95)})" if t95 else "-"
        worst = f"{max(J):.4f}" if J else "-"
        lines.append(
            f"| {r['method']} | {','.join(map(str, r['seeds']))} | {_spread(J, 4)} | "
            f"{worst} | {_spread(r['error_mean_mm'])} | {_spread(r['error_max_mm'])} | "
            f"{t95_text} | {','.join(map(str, sorted(set(r['workers']))))} | "
            f"{_spread(r['wall_min'], 1)} | {_spread(r['trial_core_min'], 1)} |"
        )
    return "\n".join(lines) + "\n"


def _plot_methods(groups: dict[str, list[dict]], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, sts in groups.items():
        n = max(st["trials"][-1]["index"] for st in sts) + 1
        grid = np.arange(n)
        curves, starts = [], []
        for st in sts:
            i, b = best_so_far(st["trials"], final_fidelity(st))
            if not len(i):
                continue  # nothing at its final fidelity yet (a note says so)
            k = np.searchsorted(i, grid, side="right") - 1  # the step function on the grid
            # before its first trial at the final fidelity a study's best there is the
            # default, J = 1 by definition
            curves.append(np.where(k >= 0, b[np.maximum(k, 0)], 1.0))
            starts.append(i[0])
        if not curves:
            continue
        c = np.array(curves)
        ok = grid >= min(starts)
        med = np.median(c[:, ok], axis=0)
        seeds = f"{len(sts)} seed" + ("s" if len(sts) > 1 else "")
        (line,) = ax.step(grid[ok], med, where="post", label=f"{name} ({seeds})")
        ax.fill_between(
            grid[ok], c[:, ok].min(axis=0), c[:, ok].max(axis=0),
            step="post", alpha=0.2, color=line.get_color(),
        )  # fmt: skip
    ax.set_xlabel("trial")
    ax.set_ylabel("best J so far, final fidelity (default = 1)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    add_legend(ax)
    ax.set_title("median over seeds; band: best to worst seed", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)


def _table_rows(studies: list[dict]) -> list[dict]:
    rows = []
    ref_done = set()
    for st in studies:
        best, ref = study_best(st)
        if ref is not None and ref["fidelity"] not in ref_done:
            ref_done.add(ref["fidelity"])
            rows.append(_row("default", ref, None))
        if best is not None:
            so_far = " (unfinished)" if st["result"] is None else ""
            rows.append(_row(_label(st) + so_far, best, ref))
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
        best = study_best(st)[0]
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
    add_legend(ax)
    fig.tight_layout()
    save_figure(fig, out / "tracking_error.png")
