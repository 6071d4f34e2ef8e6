"""Truth log: t, eta, nu and thruster forces of every simulator tick, written as .npz or .csv on close.

Columns: t (s), eta = x y z phi theta psi (NED m, rad ZYX), nu = u v w p q r (body FRD m/s, rad/s),
thruster forces (N, one per thruster), and for vehicles that report it the total mass (kg, ``mass_kg``: the
multicopter's payload releases show there). Rows are kept in memory (a 10 min run at 250 Hz is ~150 k rows,
~30 MB) and flushed by ``close()``, so two runs can be compared bit for bit.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


class TruthLog:
    """Collects rows; ``close()`` writes ``path`` (.npz: t, eta, nu, thruster_forces; .csv: a table)."""

    def __init__(self, path: str | Path, extra_columns: tuple[str, ...] = ()) -> None:
        """extra_columns: names of per-row values after the forces (e.g. ("mass_kg",))."""
        self.path = Path(path)
        if self.path.suffix not in (".npz", ".csv"):
            raise ValueError(f"truth log {str(self.path)!r}: use a .npz or .csv file name")
        if not self.path.parent.is_dir():
            raise ValueError(
                f"truth log {str(self.path)!r}: directory {str(self.path.parent)!r} does not exist"
            )
        self._rows: list[np.ndarray] = []
        self._closed = False
        self.extra_columns = tuple(extra_columns)

    def append(
        self,
        t_s: float,
        eta: np.ndarray,
        nu: np.ndarray,
        forces: np.ndarray,
        extra: list[float] | None = None,
    ) -> None:
        """One row; ``extra`` (the extra_columns' values) is used only when extra_columns were named."""
        parts = [[t_s], np.asarray(eta, float), np.asarray(nu, float), np.asarray(forces, float).reshape(-1)]
        if self.extra_columns:
            vals = list(extra) if extra is not None else []
            parts.append((vals + [math.nan] * len(self.extra_columns))[: len(self.extra_columns)])
        self._rows.append(np.concatenate(parts))

    def __len__(self) -> int:
        return len(self._rows)

    def close(self) -> None:
        """Write the file (once)."""
        if self._closed:
            return
        self._closed = True
        ne = len(self.extra_columns)
        a = np.vstack(self._rows) if self._rows else np.zeros((0, 13 + ne))
        nf = a.shape[1] - 13 - ne
        if self.path.suffix == ".npz":
            extra = {k: a[:, 13 + nf + j] for j, k in enumerate(self.extra_columns)}
            np.savez(
                self.path,
                t=a[:, 0],
                eta=a[:, 1:7],
                nu=a[:, 7:13],
                thruster_forces=a[:, 13 : 13 + nf],
                **extra,
            )
        else:
            header = ["t", "x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r"]
            header += [f"f{i}" for i in range(nf)] + list(self.extra_columns)
            np.savetxt(self.path, a, delimiter=",", header=",".join(header), comments="", fmt="%.17g")


def load_truth_log(path: str | Path) -> dict[str, np.ndarray]:
    """Read a truth log back: dict with t, eta, nu, thruster_forces (and extra columns, .npz only)."""
    path = Path(path)
    if path.suffix == ".npz":
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {"t": a[:, 0], "eta": a[:, 1:7], "nu": a[:, 7:13], "thruster_forces": a[:, 13:]}
