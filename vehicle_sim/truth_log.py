"""Truth log: t, eta, nu and thruster forces of every simulator tick, written as .npz or .csv on close.

Columns: t (s), eta = x y z phi theta psi (NED m, rad ZYX), nu = u v w p q r (body FRD m/s, rad/s),
thruster forces (N, one per thruster), faults (bit mask of the targets with an active fault,
vehicle_sim.faults.TARGET_BITS: imu 1, pressure 2, nav 4, esc 8, thruster 16, can 32, leak 64). The fault
records (when each fault started and ended, sim s) go to the .npz as ``fault_t``, ``fault_label``,
``fault_what`` ("start" | "end") and to FILE.faults.csv next to a .csv log. Rows are kept in memory (a 10 min
run at 250 Hz is ~150 k rows, ~30 MB) and flushed by ``close()``, so two runs can be compared bit for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


class TruthLog:
    """Collects rows; ``close()`` writes ``path`` (.npz: t, eta, nu, thruster_forces; .csv: a table)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.suffix not in (".npz", ".csv"):
            raise ValueError(f"truth log {str(self.path)!r}: use a .npz or .csv file name")
        if not self.path.parent.is_dir():
            raise ValueError(
                f"truth log {str(self.path)!r}: directory {str(self.path.parent)!r} does not exist"
            )
        self._rows: list[np.ndarray] = []
        self._faults: list[int] = []
        self.fault_records: list[tuple[float, str, str]] = []
        self._closed = False

    def append(
        self, t_s: float, eta: np.ndarray, nu: np.ndarray, forces: np.ndarray, faults_mask: int = 0
    ) -> None:
        self._rows.append(
            np.concatenate(
                [[t_s], np.asarray(eta, float), np.asarray(nu, float), np.asarray(forces, float).reshape(-1)]
            )
        )
        self._faults.append(int(faults_mask))

    def fault_event(self, t_s: float, label: str, what: str) -> None:
        """Record that fault ``label`` (e.g. 'esc1:silent') did ``what`` ('start' | 'end') at sim time t_s."""
        self.fault_records.append((float(t_s), str(label), str(what)))

    def __len__(self) -> int:
        return len(self._rows)

    def close(self) -> None:
        """Write the file (once)."""
        if self._closed:
            return
        self._closed = True
        a = np.vstack(self._rows) if self._rows else np.zeros((0, 13))
        mask = np.array(self._faults, dtype=np.int64)
        recs = self.fault_records
        if self.path.suffix == ".npz":
            np.savez(
                self.path,
                t=a[:, 0],
                eta=a[:, 1:7],
                nu=a[:, 7:13],
                thruster_forces=a[:, 13:],
                faults=mask,
                fault_t=np.array([r[0] for r in recs], dtype=float),
                fault_label=np.array([r[1] for r in recs], dtype=str),
                fault_what=np.array([r[2] for r in recs], dtype=str),
            )
        else:
            nf = a.shape[1] - 13
            header = ["t", "x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r"]
            header += [f"f{i}" for i in range(nf)] + ["faults"]
            table = np.column_stack([a, mask.astype(float)]) if len(a) else np.zeros((0, 14 + nf))
            np.savetxt(self.path, table, delimiter=",", header=",".join(header), comments="", fmt="%.17g")
            if recs:
                with open(self.path.with_suffix(".faults.csv"), "w", encoding="utf-8") as f:
                    f.write("t,label,what\n")
                    f.writelines(f"{t!r},{label},{what}\n" for t, label, what in recs)


def load_truth_log(path: str | Path) -> dict[str, np.ndarray]:
    """Read a truth log back: dict with t, eta, nu, thruster_forces, faults (mask per row; zeros for logs
    written before faults existed)."""
    path = Path(path)
    if path.suffix == ".npz":
        with np.load(path) as z:
            out = {k: z[k] for k in ("t", "eta", "nu", "thruster_forces")}
            out["faults"] = z["faults"] if "faults" in z else np.zeros(len(out["t"]), dtype=np.int64)
            return out
    with open(path, encoding="utf-8") as f:
        header = f.readline().strip().split(",")
    a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    has_mask = header[-1:] == ["faults"]
    end = a.shape[1] - 1 if has_mask else a.shape[1]
    mask = a[:, -1].astype(np.int64) if has_mask else np.zeros(len(a), dtype=np.int64)
    return {"t": a[:, 0], "eta": a[:, 1:7], "nu": a[:, 7:13], "thruster_forces": a[:, 13:end], "faults": mask}
