"""Truth log: t, eta, nu and thruster forces of every simulator tick, as .npz or .csv.

Columns: t (s), eta = x y z phi theta psi (NED m, rad ZYX), nu = u v w p q r (body FRD m/s, rad/s),
thruster forces (N, one per thruster).

Nothing lost: rows reach the disk (the OS) every FLUSH_PERIOD_S of wall time, so a crash (kill -9) loses at
most that much. A .csv log is appended in place (header, then whole lines). A .npz log cannot be appended:
its rows go to a journal ``<path>.part`` (a text header line, then little-endian float64 rows), and
``close()`` writes the .npz atomically (temp file + rename) and removes the journal. ``load_truth_log(path)``
reads a crashed run's journal when the .npz is missing. Rows are also kept in memory (a 10 min run at 250 Hz
is ~150 k rows, ~30 MB) so the .npz is written from them at the end: two runs compare bit for bit.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

FLUSH_PERIOD_S = 0.5
JOURNAL_MAGIC = "hil-stack truth journal v1"
_CSV_FMT = "%.17g"
_HEADER = ["t", "x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r"]


def journal_path(path: str | Path) -> Path:
    p = Path(path)
    return p.with_name(p.name + ".part")


class TruthLog:
    """Collects rows, streams them to disk every FLUSH_PERIOD_S (module docstring); ``close()`` finishes."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.suffix not in (".npz", ".csv"):
            raise ValueError(f"truth log {str(self.path)!r}: use a .npz or .csv file name")
        if not self.path.parent.is_dir():
            raise ValueError(
                f"truth log {str(self.path)!r}: directory {str(self.path.parent)!r} does not exist"
            )
        self._rows: list[np.ndarray] = []
        self._written = 0  # rows already streamed
        self._fh = None
        self._flushed = time.monotonic()
        self._closed = False

    def append(self, t_s: float, eta: np.ndarray, nu: np.ndarray, forces: np.ndarray) -> None:
        self._rows.append(
            np.concatenate(
                [[t_s], np.asarray(eta, float), np.asarray(nu, float), np.asarray(forces, float).reshape(-1)]
            )
        )
        now = time.monotonic()
        if now - self._flushed >= FLUSH_PERIOD_S:
            self.flush()
            self._flushed = now

    def __len__(self) -> int:
        return len(self._rows)

    def _open(self, ncols: int) -> None:
        if self.path.suffix == ".csv":
            self._fh = open(self.path, "w", encoding="ascii")
            self._fh.write(",".join(_HEADER + [f"f{i}" for i in range(ncols - 13)]) + "\n")
        else:
            self._fh = open(journal_path(self.path), "wb")
            self._fh.write(f"{JOURNAL_MAGIC} columns={ncols}\n".encode())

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
        if self.path.suffix == ".csv":
            if self._fh is None:
                self._open(self._rows[0].shape[0] if self._rows else 13)
            self.flush()
            self._fh.close()
            return
        if self._fh is not None:
            self.flush()
            self._fh.close()
        a = np.vstack(self._rows) if self._rows else np.zeros((0, 13))
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with open(tmp, "wb") as f:
            np.savez(f, t=a[:, 0], eta=a[:, 1:7], nu=a[:, 7:13], thruster_forces=a[:, 13:])
        os.replace(tmp, self.path)
        journal_path(self.path).unlink(missing_ok=True)


def _columns(a: np.ndarray) -> dict[str, np.ndarray]:
    return {"t": a[:, 0], "eta": a[:, 1:7], "nu": a[:, 7:13], "thruster_forces": a[:, 13:]}


def load_journal(path: str | Path) -> dict[str, np.ndarray]:
    """Rows of a .npz log's journal (a run that crashed before close); a cut last row is dropped."""
    raw = Path(path).read_bytes()
    head, _, body = raw.partition(b"\n")
    text = head.decode("ascii", "replace")
    if not text.startswith(JOURNAL_MAGIC) or "columns=" not in text:
        raise ValueError(f"{path}: not a truth-log journal")
    ncols = int(text.rsplit("columns=", 1)[1])
    n = len(body) // (8 * ncols)
    return _columns(np.frombuffer(body[: n * 8 * ncols], dtype="<f8").reshape(n, ncols))


def load_truth_log(path: str | Path) -> dict[str, np.ndarray]:
    """Read a truth log back: dict with t, eta, nu, thruster_forces. A .npz that was never closed (crash) is
    read from its journal; a .csv's cut last line is dropped."""
    path = Path(path)
    if path.suffix == ".npz":
        if not path.exists() and journal_path(path).exists():
            return load_journal(journal_path(path))
        with np.load(path) as z:
            return {k: z[k] for k in ("t", "eta", "nu", "thruster_forces")}
    lines = path.read_text().splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]
    a = np.loadtxt(lines[1:], delimiter=",", ndmin=2) if len(lines) > 1 else np.zeros((0, 13))
    return _columns(a)
