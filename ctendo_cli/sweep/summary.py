"""A sweep's results: ``summary.json``, ``summary.md`` (a table per axis, 95 % intervals) and
figures (``figures/*.png``)."""

from __future__ import annotations

import json
from pathlib import Path

from ctendo_cli.evaluation import control_eval as ce
from ctendo_cli.evaluation.stats import wilson
from ctendo_cli.sweep.cases import json_safe
from ctendo_cli.sweep.spec import SweepSpec

AXES = {"closed-loop": ("config", "seed", "noise_seed"), "cohort": ()}
CONFIG_BY_DETECTOR = "config / detector"  # the closed-loop axis of a study over detectors


def summarise(spec: SweepSpec, records: list[dict]) -> dict:
    """Rows, per-axis summaries and failures of a finished sweep."""
    failed = [{"id": r["id"], "error": r.get("error", "")} for r in records if r["status"] != "ok"]
    out: dict = {"name": spec.name, "kind": spec.kind, "n_cases": len(records),
                 "n_failed": len(failed), "failed": failed,
                 "n_skipped": sum(1 for r in records if r.get("skipped"))}
    if spec.kind == "closed-loop":
        rows = []
        for r in records:
            if not r["id"].startswith("phantom-") or "/run-" not in r["id"]:
                continue
            if r["status"] == "ok":
                rows.append(r["row"])
            else:
                p = r["params"]
                rows.append({"seed": p["seed"], "noise_seed": p["noise_seed"], "config": p["config"],
                             **({"detector": p["detector"]} if p["detector"] else {}),
                             "error": r["error"]})
        out["rows"] = rows
        axes = AXES[spec.kind] + (("detector",) if spec.detectors else ())
        out["by"] = {axis: ce.summarise(rows, axis) for axis in axes}
        if spec.detectors:  # each detector in each configuration (the acceptance compares them so)
            pairs = [{**r, CONFIG_BY_DETECTOR: f"{r['config']} / {r['detector']}"} for r in rows]
            out["by"][CONFIG_BY_DETECTOR] = ce.summarise(pairs, CONFIG_BY_DETECTOR)
    else:
        rows = [{"scan": r["id"][len("scan-"):], **(r["row"] if r["status"] == "ok" else {"error": r["error"]})}
                for r in records]
        k = sum(1 for r in rows if "error" not in r)
        out["rows"] = rows
        out["planned"] = {"k": k, "n": len(rows), "interval": list(wilson(k, len(rows)))}
    return out


def _md_closed_loop(s: dict) -> list[str]:
    lines = []
    for axis, table in s["by"].items():
        lines += [f"## By {axis.replace('_', ' ')}", "",
                  f"| {axis} | runs | success (95 % CI) | waypoint RMSE mm | tip estimate RMSE mm "
                  "| median final error mm | min clearance mm | runs below d_o | limit violation ticks "
                  "| mean time to target s |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for name, f in table.items():
            if not f["runs"]:
                lines.append(f"| {name} | 0 ({f['failed_cases']} failed) | - | - | - | - | - | - | - | - |")
                continue
            lo, hi = f["success_interval_pct"]
            tt = f["mean_time_to_target_s"]
            mc = f["min_clearance_mm"]
            te = f["tip_estimate_rmse_mm"]
            extra = f" (+{f['failed_cases']} failed)" if f["failed_cases"] else ""
            lines.append(
                f"| {name} | {f['runs']}{extra} "
                f"| {f['success_pct']:.0f} % ({lo:.0f}-{hi:.0f} %) | {f['waypoint_rmse_mm']:.3f} "
                f"| {'-' if te is None else f'{te:.3f}'} | {f['median_final_error_mm']:.2f} | {'-' if mc is None else f'{mc:.2f}'} "
                f"| {f['runs_with_clearance_violation']} | {f['limit_violation_ticks']} "
                f"| {'-' if tt is None else f'{tt:.1f}'} |")
        lines.append("")
    return lines


def _md_cohort(s: dict) -> list[str]:
    p = s["planned"]
    lines = [f"Planned: {p['k']} / {p['n']} scans (95 % CI {100 * p['interval'][0]:.0f}-"
             f"{100 * p['interval'][1]:.0f} %).", "",
             "| scan | landmarks | cavity mL | ostium mm | path mm | min clearance mm | error |",
             "|---|---|---|---|---|---|---|"]

    def f(v, fmt="{:.1f}"):
        return "-" if v is None else fmt.format(v)

    for r in s["rows"]:
        lines.append(f"| {r['scan']} | {r.get('landmarks', '-')} | {f(r.get('cavity_ml'))} "
                     f"| {f(r.get('ostium_diameter_mm'))} | {f(r.get('path_length_mm'))} "
                     f"| {f(r.get('min_clearance_mm'), '{:.2f}')} | {r.get('error', '')} |")
    return lines + [""]


def _figures(s: dict, folder: Path) -> list[Path]:
    if s["kind"] != "closed-loop" or not s["rows"]:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    table = s["by"]["config"]
    names = [n for n, f in table.items() if f["runs"]]
    paths = []
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    pct = [table[n]["success_pct"] for n in names]
    lo = [table[n]["success_pct"] - table[n]["success_interval_pct"][0] for n in names]
    hi = [table[n]["success_interval_pct"][1] - table[n]["success_pct"] for n in names]
    ax[0].bar(names, pct, yerr=[lo, hi], capsize=4, color="tab:blue")
    ax[0].set_ylabel("success, % (95 % CI)")
    ax[0].set_ylim(0, 105)
    data = [[r["waypoint_rmse_mm"] for r in s["rows"] if r.get("config") == n and "error" not in r] for n in names]
    ax[1].boxplot(data, tick_labels=names)
    ax[1].set_ylabel("waypoint RMSE, mm")
    fig.suptitle(s["name"])
    fig.tight_layout()
    p = folder / "by_config.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def write_summary(s: dict, out_dir: Path) -> dict[str, Path]:
    """summary.json, summary.md and the figures in ``out_dir``."""
    from ctendo_cli.io.artifacts import atomic_path

    out_dir = Path(out_dir)
    figs = _figures(s, out_dir / "figures")
    md = [f"# Sweep {s['name']} ({s['kind']})", "",
          f"{s['n_cases']} cases, {s['n_failed']} failed, {s['n_skipped']} already done.", ""]
    md += _md_closed_loop(s) if s["kind"] == "closed-loop" else _md_cohort(s)
    if s["failed"]:
        md += ["## Failed cases", ""] + [f"- `{f['id']}`: {f['error']}" for f in s["failed"]] + [""]
    md += [f"![{p.stem}](figures/{p.name})" for p in figs]
    paths = {"json": out_dir / "summary.json", "md": out_dir / "summary.md"}
    with atomic_path(paths["json"]) as tmp:
        tmp.write_text(json.dumps(json_safe(s), indent=1, allow_nan=False) + "\n")
    with atomic_path(paths["md"]) as tmp:
        tmp.write_text("\n".join(md) + "\n")
    return paths


def per_case_figures(s: dict) -> dict[str, dict]:
    """``{case: figures}`` of a summary (what two runs of one study must agree on)."""
    key = (lambda r: f"{r['seed']}/{r['config']}/{r.get('detector', '')}/{r['noise_seed']}") \
        if s["kind"] == "closed-loop" \
        else (lambda r: r["scan"])
    return {key(r): dict(r) for r in s["rows"]}

