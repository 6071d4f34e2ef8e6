"""The sweep's report: report.md with PNGs beside it, from the ledger's rows (hil.sweeps.stats does the
numbers).

report.md: what ran, the status counts, the pass rate (status ok: every criterion held) with its 95 %
Wilson interval, the percentiles of each metric, the worst cases (by [report] worst_by) with the command
that replays each one, and the plots: histograms.png (one panel per metric), vs_<axis>.png (each metric
against a numeric axis, points coloured by status), box_<axis>.png (a box per value of a categorical axis,
e.g. the controller).
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

from hil.sweeps.spec import SweepSpec
from hil.sweeps.stats import criterion_shares, percentiles, status_counts, wilson, worst

MAX_PLOTTED = 6  # metrics per figure (the first ones of the spec's list)
MAX_BOXES = 12  # a categorical axis with more distinct values than this gets no box plot
COLOURS = {"ok": "tab:green", "failed": "tab:orange", "diverged": "tab:red", "error": "black"}


def _f(v: Any, fmt: str = ".4g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, fmt) if isinstance(v, int | float) else str(v)


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]+", "_", name).strip("_")[:60]


def _numeric(rows: list[dict[str, Any]], axis: str) -> bool:
    vals = [r["values"].get(axis) for r in rows]
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals)


def _plots(rows: list[dict[str, Any]], axes: list[str], metrics: list[str], out: Path) -> list[str]:
    """The PNGs (file names, in out) of the report."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names: list[str] = []
    shown = metrics[:MAX_PLOTTED]
    cols = min(3, len(shown)) or 1
    nrow = math.ceil(len(shown) / cols) or 1

    def panels():
        fig, axs = plt.subplots(nrow, cols, figsize=(4.2 * cols, 3.0 * nrow), squeeze=False)
        for ax in axs.flat[len(shown) :]:
            ax.set_visible(False)
        return fig, axs.flat

    def save(fig, name: str) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=80)
        plt.close(fig)
        names.append(name)

    fig, flat = panels()
    for ax, m in zip(flat, shown):
        v = [r["metrics"].get(m) for r in rows]
        v = [x for x in v if x is not None and math.isfinite(x)]
        ax.hist(v, bins=min(30, max(5, len(v) // 4)), color="tab:blue", alpha=0.8)
        ax.set_title(m, fontsize=9)
        ax.set_ylabel("runs")
    save(fig, "histograms.png")
    for a in axes:
        if _numeric(rows, a):
            fig, flat = panels()
            for ax, m in zip(flat, shown):
                for st, c in COLOURS.items():
                    pts = [(r["values"][a], r["metrics"].get(m)) for r in rows if r["status"] == st]
                    pts = [(x, y) for x, y in pts if y is not None]
                    if pts:
                        ax.scatter(*zip(*pts), s=9, c=c, label=st, alpha=0.7)
                ax.set_xlabel(a, fontsize=8)
                ax.set_title(m, fontsize=9)
            flat[0].legend(fontsize=7)
            save(fig, f"vs_{_slug(a)}.png")
        else:
            cats = sorted({str(r["values"].get(a)) for r in rows})
            if len(cats) > MAX_BOXES:
                continue
            fig, flat = panels()
            for ax, m in zip(flat, shown):
                data = []
                for c in cats:
                    v = [r["metrics"].get(m) for r in rows if str(r["values"].get(a)) == c]
                    data.append([x for x in v if x is not None and math.isfinite(x)] or [math.nan])
                ax.boxplot(data, tick_labels=cats)
                ax.set_title(m, fontsize=9)
                ax.tick_params(axis="x", labelsize=7, rotation=20)
            save(fig, f"box_{_slug(a)}.png")
    return names


def _share(k: int, n: int) -> str:
    lo, hi = wilson(k, n)
    return f"{k}/{n} = {100 * k / n:.0f} % ({100 * lo:.0f}-{100 * hi:.0f})" if n else "-"


def _shares(spec: SweepSpec, rows: list[dict[str, Any]], axes: list[str]) -> list[str]:
    """The share of runs within each criterion and ok, overall and per value of each categorical axis
    (the table "how often within the paper's figure" per controller)."""
    if not spec.criteria or not rows:
        return []
    groups: list[tuple[str, list[dict[str, Any]]]] = [("all runs", rows)]
    for a in axes:
        if not _numeric(rows, a):
            cats = sorted({str(r["values"].get(a)) for r in rows})
            if len(cats) <= MAX_BOXES:
                groups += [(f"{a} = {c}", [r for r in rows if str(r["values"].get(a)) == c]) for c in cats]
    head = [str(c) for c in spec.criteria]
    lines = ["Share of runs within each criterion, and ok (95 % Wilson interval in brackets, %):", "",
             "| runs | " + " | ".join(f"`{h}`" for h in head) + " | ok |",
             "|---|" + "---|" * (len(head) + 1)]  # fmt: skip
    for label, rs in groups:
        sh = criterion_shares(rs, spec.criteria)
        ok = sum(r["status"] == "ok" for r in rs)
        lines.append(
            f"| {label} | " + " | ".join(_share(*sh[h]) for h in head) + f" | {_share(ok, len(rs))} |"
        )
    return [*lines, ""]


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts and the pass rate with its 95 % interval."""
    c = status_counts(rows)
    n = len(rows)
    lo, hi = wilson(c["ok"], n)
    return {"runs": n, **c, "pass_rate": c["ok"] / n if n else math.nan, "ci95": (lo, hi)}


def write_report(spec: SweepSpec, rows: list[dict[str, Any]], metrics: list[str], out: Path,
                 plots: bool = True, vehicle_kind: bool = True) -> Path:  # fmt: skip
    """report.md (and its PNGs) in out; its path. vehicle_kind False: a delivery sweep (no divergence
    check, no sensor-noise seed)."""
    axes = [a.name for a in spec.axes]
    s = summary(rows)
    lo, hi = s["ci95"]
    lines = [f"# Sweep {spec.name}", ""]
    if spec.description:
        lines += [spec.description, ""]
    lines += [
        f"Scenario `{Path(spec.scenario).name}`, path {spec.path}, {spec.n_runs} runs "
        f"({spec.grid_points} grid point(s) x {spec.samples} samples), sweep seed {spec.seed}"
        + (", " if vehicle_kind else ". ")
        + (f"sensor noise seed {spec.noise_seed}. " if vehicle_kind else "")
        + "Axes: "
        + (", ".join(f"`{a}`" for a in axes) or "none")
        + ".",
        "",
        "Criteria (all must hold for ok): "
        + ("; ".join(f"`{c}`" for c in spec.criteria) or "none")
        + (f"; diverged: position error beyond {spec.diverged_m:g} m." if vehicle_kind else "."),
        "",
        "| runs | ok | failed | diverged | error | pass rate | 95 % interval (Wilson) |",
        "|---|---|---|---|---|---|---|",
        f"| {s['runs']} | {s['ok']} | {s['failed']} | {s['diverged']} | {s['error']} | "
        f"{100 * s['pass_rate']:.1f} % | {100 * lo:.1f} - {100 * hi:.1f} % |",
        "",
        *_shares(spec, rows, axes),
        "## Metrics (over the runs that gave a value)",
        "",
        "| metric | n | mean | p5 | p50 | p95 | max |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in metrics:
        p = percentiles(rows, m)
        lines.append(
            f"| {m} | {p['n']} | {_f(p['mean'])} | {_f(p['p5'])} | {_f(p['p50'])} | {_f(p['p95'])} | "
            f"{_f(p['max'])} |"
        )
    by = spec.worst_by or metrics[0]
    lines += ["", f"## The {spec.worst} worst runs by {by}", "",
              "| run | status | " + " | ".join(axes) + f" | {by} | message |",
              "|---|---|" + "---|" * len(axes) + "---|---|"]  # fmt: skip
    for r in worst(rows, by, spec.worst):
        vals = " | ".join(_f(r["values"].get(a)) for a in axes)
        lines.append(
            f"| {r['run']} | {r['status']} | {vals}{' | ' if axes else ''}{_f(r['metrics'].get(by))} | "
            f"{r['message'] or '-'} |"
        )
    lines += ["", "Replay one run with its full run folder:", ""]
    lines += [f"    {r['replay']}" for r in worst(rows, by, min(spec.worst, 3))]
    out.mkdir(parents=True, exist_ok=True)
    if plots and rows:
        lines += ["", "## Plots", ""]
        lines += [f"![{n}]({n})" for n in _plots(rows, axes, metrics, out)]
    p = out / "report.md"
    p.write_text("\n".join(lines) + "\n")
    return p
