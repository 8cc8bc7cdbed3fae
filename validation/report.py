"""The validation folder's files: validation.json, report.md and its plots."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from twin_cosim.validation.checks import CheckResult
from twin_cosim.validation.replay import replay_plot


def _save(fig, out: Path, name: str) -> str:
    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def _timing_plot(out: Path, r: CheckResult) -> str:
    dt_ms = r.series["dt"] * 1e3
    fig, ax = plt.subplots(figsize=(6, 3.5))
    # Bins no finer than the data allow (a short or perfectly regular log has one value).
    lo, hi = float(dt_ms.min()), float(dt_ms.max())
    bins = max(1, min(100, len(dt_ms) // 5))
    ax.hist(dt_ms, bins=bins, range=(lo - 1e-6, hi + 1e-6), log=True)
    ax.axvline(r.figures["period_ms"], color="k", lw=0.8, ls="--", label="median period")
    ax.set_xlabel("interval between rows [ms]")
    ax.set_ylabel("rows")
    ax.set_title("sample intervals (gaps on the right)")
    ax.legend()
    return _save(fig, out, "timing.png")


def _tcp_plot(out: Path, r: CheckResult) -> str:
    s = r.series
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(s["t"] - s["t"][0], s["position_mm"], lw=0.7, label="as logged")
    if r.figures["tcp_offset_detected"]:
        ax.plot(s["t"] - s["t"][0], s["position_after_offset_mm"], lw=0.7, label="after TCP offset")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("|p_log - FK(q)| [mm]")
    ax.set_title("TCP position: the robot's own against the twin's kinematics")
    ax.legend()
    return _save(fig, out, "tcp_error.png")


def _torque_plot(
    out: Path, r: CheckResult, names: list[str], after: CheckResult | None = None
) -> str:
    """Per joint residual over time; with ``after`` (the calibrated twin), a second
    panel on the same scale."""
    panels = [("the twin as given", r)] + ([("calibrated", after)] if after else [])
    fig, axes = plt.subplots(
        len(panels), 1, figsize=(7, 3.2 * len(panels)), sharex=True, sharey=True, squeeze=False
    )
    t0 = r.series["t"][0]
    for ax, (title, check) in zip(axes[:, 0], panels):
        s = check.series
        for j, name in enumerate(names):
            ax.plot(s["t"] - t0, s["residual_nm"][:, j], lw=0.6, label=name)
        ax.set_ylabel("logged - inverse dynamics [N m]", fontsize=8)
        ax.set_title(f"joint torque residual: {title}")
    axes[0, 0].legend(ncol=3, fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    return _save(fig, out, "torque_residual.png")


def _closed_loop_plot(out: Path, r: CheckResult) -> str:
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.plot(r.series["t"], r.series["tracking_mm_log"], lw=0.8, label="log")
    ax.plot(
        r.series["t"], r.series["tracking_mm_twin"], lw=0.8, label=f"twin ({r.figures['plant']})"
    )
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tracking error [mm]")
    ax.set_title("the log's task rerun on the twin")
    ax.legend()
    return _save(fig, out, "closed_loop.png")


def _markdown(record: dict, results: dict[str, CheckResult], plots: dict[str, str]) -> str:
    v = record["verdict"]
    lines = [
        f"# Validation of the twin against `{Path(record['log']['path']).name}`",
        "",
        f"Log: `{record['log']['path']}` ({record['log']['format']}, "
        f"{record['log']['samples']} rows).",
        "",
        "**Verdict: "
        + ("within the thresholds**" if v["within_thresholds"] else "outside the thresholds**")
        + ("" if v["within_thresholds"] else f" ({', '.join(v['failed'])})"),
        "",
        "| check | figure | value | limit | status |",
        "|---|---|---|---|---|",
    ]
    for row in v["thresholds"]:
        value = f"{row['value']:.4g}" if "value" in row else "-"
        status = row["status"] + (f" ({row['reason']})" if row.get("reason") else "")
        lines.append(
            f"| {row['check']} | {row['key']} ({row['what']}) | {value} | "
            f"{row['limit']:g} | {status} |"
        )
    for name, r in results.items():
        lines += ["", f"## {name}", ""]
        if r.status != "ok":
            lines.append(f"Skipped: {r.reason} (needs {', '.join(r.needs)}).")
            continue
        lines += [f"- {n}" for n in r.notes]
        if name in plots:
            lines += ["", f"![{name}]({plots[name]})"]
    if "calibration" in record:
        lines += _calibration_lines(record["calibration"])
    return "\n".join(lines) + "\n"


def _cell(e: dict, scale: float = 1.0, digits: int = 4) -> str:
    se = "?" if e["std_error"] is None else f"{e['std_error'] * scale:.2g}"
    text = f"{e['value'] * scale:.{digits}g} ± {se}"
    return text if e["identifiable"] else text + " (not identifiable: too little excitation)"


def _calibration_lines(c: dict) -> list[str]:
    lines = [
        "",
        "## calibration",
        "",
        f"Least squares on the first "
        f"{c.get('train_fraction', c.get('kinematics', {}).get('train_fraction', 0.7)):.0%} "
        "of the log; residuals on the rest. Standard errors assume independent residuals "
        "(lower bounds).",
        "",
    ]
    if "payload" in c:
        p = c["payload"]
        com = p["com_m"]
        lines.append(f"- payload mass: {_cell(p['mass_kg'])} kg")
        if com["value"] is None:
            lines.append("- payload centre of mass: none (no payload to speak of)")
        else:
            lines.append(
                "- payload centre of mass (tool0): ("
                + ", ".join(f"{x * 1e3:.1f}" for x in com["value"])
                + ") mm ± ("
                + ", ".join(f"{x * 1e3:.2g}" for x in com["std_error"])
                + ") mm"
                + ("" if com["identifiable"] else " (not identifiable)")
            )
    if "delay_s" in c:
        d = c["delay_s"]
        lines.append(
            f"- actuation delay: {d['value'] * 1e3:.1f} ms (resolution "
            f"{d['resolution_s'] * 1e3:.1f} ms)"
        )
    rows = [
        ("armature [kg m^2]", "armature_kg_m2"),
        ("viscous [N m s/rad]", "viscous_nm_s_per_rad"),
        ("Coulomb [N m]", "coulomb_nm"),
    ]
    present = [(label, key) for label, key in rows if key in c]
    if present:
        lines += ["", "| joint | " + " | ".join(label for label, _ in present) + " |"]
        lines.append("|---|" + "---|" * len(present))
        for j in range(6):
            lines.append(
                f"| {j + 1} | " + " | ".join(_cell(c[key][j]) for _, key in present) + " |"
            )
    if "held_back" in c:
        lines += _held_back_lines(c["held_back"])
    if "kinematics" in c:
        lines += _kinematics_lines(c["kinematics"])
    lines += [
        "",
        "`twin.toml` holds the calibrated twin (payload, armature, kinematics, friction, "
        "delay; what the log could not identify kept as given, said in its comments) for "
        "`run --twin`, `tune --twin` and `fmu build --twin`.",
    ]
    return lines


def _held_back_lines(h: dict) -> list[str]:
    return [
        "",
        f"Held-back torque residual ({h['samples']} samples), RMS N m per joint: before "
        + ", ".join(f"{x:.3f}" for x in h["rms_nm_before"])
        + "; after "
        + ", ".join(f"{x:.3f}" for x in h["rms_nm_after"])
        + f" (all joints {h['rms_nm_all_before']:.3f} -> {h['rms_nm_all_after']:.3f}).",
    ]


def _kinematics_lines(k: dict) -> list[str]:
    b, a = k["held_back"]["before"], k["held_back"]["after"]
    lines = [
        "",
        "### kinematics (DH deltas)",
        "",
        f"Gauss-Newton on FK(actual_q) against actual_TCP_pose ({k['rows_used']} rows; 1 mrad "
        f"weighs as {k['rotation_weight_m'] * 1e3:g} mm), with a constant TCP offset. Held-back "
        f"({k['held_back']['rows']} rows): {b['position_mm']['rms']:.4f} -> "
        f"{a['position_mm']['rms']:.4f} mm RMS, {b['orientation_mrad']['rms']:.4f} -> "
        f"{a['orientation_mrad']['rms']:.4f} mrad RMS.",
        "",
        "| joint | "
        + " | ".join(f"{kind} [{d['unit']}]" for kind, d in k["dh_deltas"].items())
        + " |",
        "|---|" + "---|" * len(k["dh_deltas"]),
    ]
    for j in range(6):
        cells = []
        for d in k["dh_deltas"].values():
            se = d["se"][j]
            cells.append(
                f"{d['value'][j]:.3g} ± {se:.2g}" if d["identified"][j] else "not identified"
            )
        lines.append(f"| {j + 1} | " + " | ".join(cells) + " |")
    for name, why in k["unidentifiable_reasons"].items():
        lines.append(f"- {name}: {why}")
    return lines


def write_report(folder: Path, record: dict, results: dict[str, CheckResult]) -> None:
    plots = {}
    if results["timing"].status == "ok":
        plots["timing"] = _timing_plot(folder, results["timing"])
    if results["kinematics"].status == "ok":
        plots["kinematics"] = _tcp_plot(folder, results["kinematics"])
    if results["dynamics"].status == "ok":
        names = list(results["dynamics"].figures["rms_nm"])
        after = results.get("dynamics_calibrated")
        after = after if after is not None and after.status == "ok" else None
        plots["dynamics"] = _torque_plot(folder, results["dynamics"], names, after)
    if "closed_loop" in results and results["closed_loop"].status == "ok":
        plots["closed_loop"] = _closed_loop_plot(folder, results["closed_loop"])
    if "replay" in results and results["replay"].status == "ok":
        plots["replay"] = replay_plot(folder, results["replay"])
    (folder / "report.md").write_text(_markdown(record, results, plots))
    # The marker of a whole folder: written last.
    (folder / "validation.json").write_text(json.dumps(record, indent=1, default=_json))


def _json(x: object) -> object:
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON: {type(x).__name__}")
