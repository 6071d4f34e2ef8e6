"""Truth log: t, eta, nu and thruster forces of every simulator tick, as .npz or .csv.

Columns: t (s), eta = x y z phi theta psi (NED m, rad ZYX), nu = u v w p q r (body FRD m/s, rad/s),
thruster forces (N, one per thruster), then the vehicle's extra columns (e.g. ``mass_kg``, the multicopter's
total mass: its payload releases show there), then ``faults`` (bit mask of the targets with an active fault,
vehicle_sim.faults.board.TARGET_BITS: imu 1, pressure 2, nav 4, esc 8, thruster 16, can 32, leak 64). The
fault
records (when each fault started and ended, sim s) go to the .npz as ``fault_t``, ``fault_label``,
``fault_what`` ("start" | "end") and to FILE.faults.csv next to a .csv log.

Nothing lost: rows reach the disk (the OS) every FLUSH_PERIOD_S of wall time, so a crash (kill -9) loses at
most that much. A .csv log is appended in place (header, then whole lines). A .npz log cannot be appended:
its rows go to a journal ``<path>.part`` (a text header line, then little-endian float64 rows), and
``close()`` writes the .npz atomically (temp file + rename) and removes the journal. ``load_truth_log(path)``
reads a crashed run's journal when the .npz is missing (fault records are then lost; the mask is kept).
Rows are also kept in memory (a 10 min run at 250 Hz is ~150 k rows, ~30 MB) so the .npz is written from
them at the end: two runs compare bit for bit.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

FLUSH_PERIOD_S = 0.5
JOURNAL_MAGIC = "hil-stack truth journal v2"
_CSV_FMT = "%.17g"
_HEADER = ["t", "x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r"]
_STATE_COLS = 13


def journal_path(path: str | Path) -> Path:
    p = Path(path)
    return p.with_name(p.name + ".part")


class TruthLog:
    """Collects rows, streams them to disk every FLUSH_PERIOD_S (module docstring); ``close()`` finishes."""

    def __init__(self, path: str | Path, extra_columns: tuple[str, ...] = ()) -> None:
        """extra_columns: names of per-row values after the forces (e.g. ("mass_kg",))."""
        self.path = Path(path)
        if self.path.suffix not in (".npz", ".csv"):
            raise ValueError(f"truth log {str(self.path)!r}: use a .npz or .csv file name")
        if not self.path.parent.is_dir():
            raise ValueError(
                f"truth log {str(self.path)!r}: directory {str(self.path.parent)!r} does not exist"
            )
        self.extra_columns = tuple(extra_columns)
        self._rows: list[np.ndarray] = []
        self.fault_records: list[tuple[float, str, str]] = []
        self._written = 0  # rows already streamed
        self._fh = None
        self._flushed = time.monotonic()
        self._closed = False

    def append(
        self,
        t_s: float,
        eta: np.ndarray,
        nu: np.ndarray,
        forces: np.ndarray,
        extra: list[float] | None = None,
        faults_mask: int = 0,
    ) -> None:
        """One row; ``extra`` (the extra_columns' values, NaN where missing) is used only when extra_columns
        were named; ``faults_mask`` is the active-fault bit mask."""
        parts = [[t_s], np.asarray(eta, float), np.asarray(nu, float), np.asarray(forces, float).reshape(-1)]
        if self.extra_columns:
            vals = list(extra) if extra is not None else []
            parts.append((vals + [math.nan] * len(self.extra_columns))[: len(self.extra_columns)])
        parts.append([float(faults_mask)])
        self._rows.append(np.concatenate(parts))
        now = time.monotonic()
        if now - self._flushed >= FLUSH_PERIOD_S:
            self.flush()
            self._flushed = now

    def fault_event(self, t_s: float, label: str, what: str) -> None:
        """Record that fault ``label`` (e.g. 'esc1:silent') did ``what`` ('start' | 'end') at sim time t_s."""
        self.fault_records.append((float(t_s), str(label), str(what)))

    def __len__(self) -> int:
        return len(self._rows)

    def _names(self, ncols: int) -> list[str]:
        nf = ncols - _STATE_COLS - len(self.extra_columns) - 1
        return _HEADER + [f"f{i}" for i in range(nf)] + list(self.extra_columns) + ["faults"]

    def _open(self, ncols: int) -> None:
        names = ",".join(self._names(ncols))
        if self.path.suffix == ".csv":
            self._fh = open(self.path, "w", encoding="ascii")
            self._fh.write(names + "\n")
        else:
            self._fh = open(journal_path(self.path), "wb")
            self._fh.write(f"{JOURNAL_MAGIC} names={names}\n".encode())

    def flush(self) -> None:
        """Stream the rows not yet on disk (whole rows only)."""
        new = self._rows[self._written :]
        if not new:
            return
        a = np.vstack(new)
        if self._fh is None:
            self._open(a.shape[1])
        if self.path.suffix == ".csv":
            np.savetxt(self._fh, a, delimiter=",", fmt=_CSV_FMT)
        else:
            self._fh.write(np.ascontiguousarray(a, dtype="<f8").tobytes())
        self._fh.flush()
        self._written = len(self._rows)

    def close(self) -> None:
        """Write the file (once): the rest of a .csv, or the whole .npz (atomically) and drop the journal."""
        if self._closed:
            return
        self._closed = True
        empty_cols = _STATE_COLS + len(self.extra_columns) + 1
        recs = self.fault_records
        if self.path.suffix == ".csv":
            if self._fh is None:
                self._open(self._rows[0].shape[0] if self._rows else empty_cols)
            self.flush()
            self._fh.close()
            if recs:
                with open(self.path.with_suffix(".faults.csv"), "w", encoding="utf-8") as f:
                    f.write("t,label,what\n")
                    f.writelines(f"{t!r},{label},{what}\n" for t, label, what in recs)
            return
        if self._fh is not None:
            self.flush()
            self._fh.close()
        a = np.vstack(self._rows) if self._rows else np.zeros((0, empty_cols))
        cols = _split(a, self._names(a.shape[1]))
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with open(tmp, "wb") as f:
            np.savez(
                f,
                **cols,
                fault_t=np.array([r[0] for r in recs], dtype=float),
                fault_label=np.array([r[1] for r in recs], dtype=str),
                fault_what=np.array([r[2] for r in recs], dtype=str),
            )
        os.replace(tmp, self.path)
        journal_path(self.path).unlink(missing_ok=True)


def _split(a: np.ndarray, names: list[str]) -> dict[str, np.ndarray]:
    """Columns by name: t, eta, nu, thruster_forces, the extras, faults (int mask; zeros for old logs)."""
    forces = [i for i, n in enumerate(names) if n[:1] == "f" and n[1:].isdigit()]
    nf = len(forces)
    out = {"t": a[:, 0], "eta": a[:, 1:7], "nu": a[:, 7:13], "thruster_forces": a[:, 13 : 13 + nf]}
    for j, name in enumerate(names[13 + nf :], start=13 + nf):
        out[name] = a[:, j]
    out["faults"] = out["faults"].astype(np.int64) if "faults" in out else np.zeros(len(a), dtype=np.int64)
    return out


def load_journal(path: str | Path) -> dict[str, np.ndarray]:
    """Rows of a .npz log's journal (a run that crashed before close); a cut last row is dropped."""
    raw = Path(path).read_bytes()
    head, _, body = raw.partition(b"\n")
    text = head.decode("ascii", "replace")
    if not text.startswith(JOURNAL_MAGIC) or "names=" not in text:
        raise ValueError(f"{path}: not a truth-log journal")
    names = text.split("names=", 1)[1].split(",")
    ncols = len(names)
    n = len(body) // (8 * ncols)
    return _split(np.frombuffer(body[: n * 8 * ncols], dtype="<f8").reshape(n, ncols), names)


def load_truth_log(path: str | Path) -> dict[str, np.ndarray]:
    """Read a truth log back: dict with t, eta, nu, thruster_forces, the extra columns and faults (mask per
    row). A .npz that was never closed (crash) is read from its journal; a .csv's cut last line is dropped."""
    path = Path(path)
    if path.suffix == ".npz":
        if not path.exists() and journal_path(path).exists():
            return load_journal(journal_path(path))
        with np.load(path) as z:
            out = {k: z[k] for k in z.files if not k.startswith("fault_")}
            if "faults" not in out:
                out["faults"] = np.zeros(len(out["t"]), dtype=np.int64)
            return out
    lines = path.read_text().splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]
    names = lines[0].strip().split(",") if lines else list(_HEADER)
    a = np.loadtxt(lines[1:], delimiter=",", ndmin=2) if len(lines) > 1 else np.zeros((0, len(names)))
    return _split(a, names)
