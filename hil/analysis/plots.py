"""Plots of a run in the style of the seeds' figures (matplotlib, Agg backend, PNG files).

Each function takes the run arrays (hil.run.result.RunResult.arrays; scenario time t in s) and writes one
PNG:
- tracking.png: top view (north vs east) of truth and reference, and x, y, z, psi over time;
- pose_errors.png: position (m) and attitude (deg) errors per DOF, e = eta - eta_r;
- velocity_errors.png: body velocity errors per DOF, e_v = nu - J^-1 eta_r_dot (m/s, deg/s);
- thrust.png: thrust per thruster (N) and the allocator's saturation scale;
- adaptive.png: the controller's telemetry() values (adaptive parameter norms; for the PID its integral
  terms and error components), one panel per value.
Events are drawn as dotted vertical lines labelled with their names.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.analysis.metrics import DOF_NAMES, VEL_NAMES, pose_errors, velocity_errors

DEG = 180.0 / np.pi
#: the figures committed under docs/ (results.md, multicopter.md): readable in the page, small in git
DOC_DPI = 90


def pyplot():
    """matplotlib.pyplot on the Agg backend in this module's style. Imported lazily (a heavy
    third-party package): `hil scenario list` and the runners never load it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3, "figure.dpi": 100})
    return plt


def _events(ax, events, label: bool = False) -> None:
    for te, name in events or []:
        ax.axvline(te, color="tab:red", ls=":", lw=1)
        if label:
            ax.annotate(name, (te, 1.0), xycoords=("data", "axes fraction"), rotation=90, va="top",
                        ha="right", fontsize=7, color="tab:red")  # fmt: skip


def _unwrap_nan(a: np.ndarray) -> np.ndarray:
    out = np.array(a, dtype=float)
    ok = np.isfinite(out)
    out[ok] = np.unwrap(out[ok])
    return out


def save_figure(fig, path: Path, dpi: float | None = None) -> Path:
    """Lay out, write (PNG; ``dpi`` None: the style's 100) and close a figure; returns ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)
    return path


def plot_tracking(a: dict, events, path: Path, title: str = "") -> Path:
    plt = pyplot()
    t, eta, ref = a["t"], a["eta"], a["eta_ref"]
    fig = plt.figure(figsize=(11, 6))
    ax0 = fig.add_subplot(1, 2, 1)
    ax0.plot(ref[:, 1], ref[:, 0], "k--", lw=1, label="reference")
    ax0.plot(eta[:, 1], eta[:, 0], "tab:blue", lw=1.2, label="vehicle (truth)")
    for te, name in events or []:
        k = int(np.searchsorted(t, te))
        if k < len(t):
            ax0.plot(eta[k, 1], eta[k, 0], "o", color="tab:red")
            ax0.annotate(name, (eta[k, 1], eta[k, 0]), fontsize=7, color="tab:red")
    ax0.set_xlabel("east (m)")
    ax0.set_ylabel("north (m)")
    ax0.set_aspect("equal", adjustable="datalim")
    ax0.legend(loc="best", fontsize=8)
    ax0.set_title("path, top view")
    for j, (i, lab) in enumerate(
        [(0, "x north (m)"), (1, "y east (m)"), (2, "z depth (m)"), (5, "psi (deg)")]
    ):
        ax = fig.add_subplot(4, 2, 2 * j + 2)
        s = DEG if i >= 3 else 1.0
        r, y = ref[:, i], eta[:, i]
        if i >= 3:  # continuous heading: unwrap both, the truth on the reference's branch
            r = _unwrap_nan(r)
            y = r + ((y - r + np.pi) % (2 * np.pi) - np.pi)
        ax.plot(t, r * s, "k--", lw=1)
        ax.plot(t, y * s, "tab:blue", lw=1.2)
        if i == 2:
            ax.invert_yaxis()
        ax.set_ylabel(lab)
        _events(ax, events)
        if j == 3:
            ax.set_xlabel("t (s)")
    fig.suptitle(title)
    return save_figure(fig, path)


def plot_pose_errors(a: dict, events, path: Path, title: str = "") -> Path:
    plt = pyplot()
    t = a["t"]
    e = pose_errors(a["eta"], a["eta_ref"])
    fig, axes = plt.subplots(6, 1, sharex=True, figsize=(9, 9))
    units = ["m", "m", "m", "deg", "deg", "deg"]
    for i, ax in enumerate(axes):
        s = DEG if i >= 3 else 1.0
        ax.plot(t, e[:, i] * s, lw=1, color="tab:blue" if i < 3 else "tab:green")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"e_{DOF_NAMES[i]} ({units[i]})")
        _events(ax, events, label=(i == 0))
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title or "position and attitude errors, e = eta - eta_r")
    return save_figure(fig, path)


def plot_velocity_errors(a: dict, events, path: Path, title: str = "") -> Path:
    plt = pyplot()
    t = a["t"]
    ev = velocity_errors(a["eta"], a["nu"], a["eta_ref_dot"])
    fig, axes = plt.subplots(6, 1, sharex=True, figsize=(9, 9))
    units = ["m/s", "m/s", "m/s", "deg/s", "deg/s", "deg/s"]
    for i, ax in enumerate(axes):
        s = DEG if i >= 3 else 1.0
        ax.plot(t, ev[:, i] * s, lw=1, color="tab:purple")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"e_{VEL_NAMES[i]} ({units[i]})")
        _events(ax, events, label=(i == 0))
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title or "body velocity errors, e_v = nu - J(eta)^-1 eta_r_dot")
    return save_figure(fig, path)


def plot_thrust(a: dict, events, path: Path, title: str = "", names: list[str] | None = None) -> Path:
    plt = pyplot()
    t, f = a["t"], a["forces"]
    n = f.shape[1]
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(9, 6), gridspec_kw={"height_ratios": [4, 1]})
    cmap = plt.get_cmap("tab10")
    for j in range(n):
        lab = names[j] if names and j < len(names) else f"T{j + 1}"
        axes[0].plot(t, f[:, j], lw=1, color=cmap(j % 10), label=lab)
    axes[0].set_ylabel("thrust (N)")
    axes[0].legend(ncol=min(n, 8), fontsize=7, loc="upper right")
    _events(axes[0], events, label=True)
    axes[1].plot(t, a.get("scale", np.ones_like(t)), color="k", lw=1)
    axes[1].set_ylabel("sat. scale")
    axes[1].set_ylim(-0.05, 1.1)
    axes[1].set_xlabel("t (s)")
    fig.suptitle(title or "thrust per thruster")
    return save_figure(fig, path)


def plot_adaptive(a: dict, events, path: Path, title: str = "") -> Path:
    plt = pyplot()
    t = a["t"]
    keys = sorted(k for k in a if k.startswith("tele_"))
    n = max(len(keys), 1)
    fig, axes = plt.subplots(n, 1, sharex=True, figsize=(9, max(2.0, 1.3 * n)), squeeze=False)
    if not keys:
        axes[0, 0].text(0.5, 0.5, "no controller telemetry recorded in this run", ha="center", va="center")
    for ax, k in zip(axes[:, 0], keys):
        ax.plot(t, a[k], lw=1, color="tab:orange")
        ax.set_ylabel(k[5:], rotation=0, ha="right", fontsize=8)
        _events(ax, events)
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle(title or "controller states (telemetry)")
    return save_figure(fig, path)


def make_plots(a: dict, events, out_dir: Path, title: str = "", thruster_names=None) -> list[Path]:
    """All plots of a run into out_dir; returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return [
        plot_tracking(a, events, out_dir / "tracking.png", title),
        plot_pose_errors(a, events, out_dir / "pose_errors.png"),
        plot_velocity_errors(a, events, out_dir / "velocity_errors.png"),
        plot_thrust(a, events, out_dir / "thrust.png", names=thruster_names),
        plot_adaptive(a, events, out_dir / "adaptive.png"),
    ]
