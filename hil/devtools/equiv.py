"""Behaviour check for refactors: every shipped scenario, in process and over the HIL path, against recorded
digests.

`python -m hil.devtools.equiv` runs each bundled scenario (hil/scenarios/*.toml, the multicopter delivery ones
included) through the public command `hil scenario run NAME --path P` in a fresh process and digests what the
run
produced: every array of its .npz files (dtype, shape and bytes), metrics.json and the deterministic part of
run.json (events, info; not the wall time). It compares them with `equiv_digests.json` beside this file and
prints
one line per run: `same`, or the files and arrays that differ. Exit 0 only when all are the same.

Why through the command line: the check must mean the same before and after a change of the code's layout, so
it
touches nothing inside the packages. Options: `--record` writes the digests (do this only at a head whose
behaviour is the reference, and say which in the commit); `--only NAME[,NAME]`, `--path inprocess|hil`;
`--keep DIR` keeps the run folders, and `--compare DIR_A DIR_B` then reports, array by array, the largest
relative
difference between two kept sets (to show that a stated difference is round-off).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

DIGESTS = Path(__file__).with_name("equiv_digests.json")
SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"
PATHS = ("inprocess", "hil")
REPO = Path(__file__).resolve().parents[2]
# run.json keys that depend on the wall clock, and info keys that depend on the free bus a run was given.
WALL_KEYS = {"wall_s", "speed_x_real_time"}
INFO_KEYS = {"total_wall_s", "bus"}
# Runs that cannot be bit-identical, and why: the multicopter delivery over the HIL path runs the simulator
# and
# the autopilot in lockstep, but the ground station that arms and starts the mission is a real-time agent, so
# the
# mission starts at a sim time that varies by tens of ms from run to run (10.011 s and 10.056 s at one head).
# For these the numbers of hil_metrics.json are compared with a tolerance (TOL_ABS + TOL_REL * size) that is
# about twice that spread: it catches a changed behaviour, not round-off.
TOLERANT = {"seed004-delivery/hil", "seed004-delivery-calm/hil"}
TOLERANT_SKIP = {"wall_s", "samples", "mission_start_s"}
TOL_ABS, TOL_REL = 0.05, 0.05


def scenario_names() -> list[str]:
    """The bundled scenario names, every kind."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def _digest_bytes(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()[:20]


def _digest_json(obj) -> str:
    return _digest_bytes(json.dumps(obj, sort_keys=True).encode())


def digest_run(folder: Path) -> dict[str, str]:
    """Digest of each deterministic output of a run folder: `file:array` for npz arrays, `file` for JSON."""
    out: dict[str, str] = {}
    for f in sorted(folder.glob("*.npz")):
        with np.load(f) as z:
            for k in sorted(z.files):
                a = np.ascontiguousarray(z[k])
                out[f"{f.name}:{k}"] = _digest_bytes(f"{a.dtype.str}{a.shape}".encode() + a.tobytes())
    m = folder / "metrics.json"
    if m.is_file():
        out["metrics.json"] = _digest_json(json.loads(m.read_text()))
    r = folder / "run.json"
    if r.is_file():
        run = json.loads(r.read_text())
        run = {k: v for k, v in run.items() if k not in WALL_KEYS}
        if isinstance(run.get("info"), dict):
            run["info"] = {k: v for k, v in run["info"].items() if k not in INFO_KEYS}
        if isinstance(run.get("vehicle"), str) and run["vehicle"].startswith(str(REPO)):
            run["vehicle"] = Path(run["vehicle"]).relative_to(REPO).as_posix()  # where the checkout is
        out["run.json"] = _digest_json(run)
    return out


def _leaves(obj, prefix=""):
    """(dotted key, number) for every number in a JSON object."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k not in TOLERANT_SKIP:
                yield from _leaves(v, f"{prefix}{k}.")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _leaves(v, f"{prefix}{i}.")
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        yield prefix.rstrip("."), float(obj)


def numbers_run(folder: Path) -> dict[str, float]:
    """The numbers of a run folder's hil_metrics.json (the TOLERANT runs)."""
    return dict(_leaves(json.loads((folder / "hil_metrics.json").read_text())))


def diff_numbers(want: dict[str, float], got: dict[str, float]) -> list[str]:
    """Keys whose numbers differ beyond the tolerance, are missing or are new."""
    keys = sorted(set(want) | set(got))
    return [
        k
        for k in keys
        if k not in want
        or k not in got
        or abs(want[k] - got[k]) > TOL_ABS + TOL_REL * max(abs(want[k]), abs(got[k]))
    ]


def run_one(name: str, path: str, folder: Path) -> tuple[dict, str]:
    """Run one scenario on one path into folder; (digests, error text or '')."""
    cmd = [sys.executable, "-m", "hil", "scenario", "run", name, "--path", path, "--out", str(folder)]
    cmd.append("--no-progress")
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=1200)
    if p.returncode != 0:
        tail = (p.stderr or p.stdout).strip().splitlines()[-1:] or ["(no output)"]
        return {}, f"exit {p.returncode}: {tail[0]}"
    return (numbers_run(folder) if f"{name}/{path}" in TOLERANT else digest_run(folder)), ""


def diff(want: dict[str, str], got: dict[str, str]) -> list[str]:
    """Names whose digests differ, are missing or are new."""
    keys = sorted(set(want) | set(got))
    return [k for k in keys if want.get(k) != got.get(k)]


def compare_dirs(a: Path, b: Path) -> int:
    """Largest relative difference of every array between two kept sets of run folders; 0 when all equal."""
    worst = 0.0
    for fa in sorted(a.glob("*/*.npz")):
        fb = b / fa.relative_to(a)
        if not fb.is_file():
            print(f"{fa.relative_to(a)}: missing in {b}")
            continue
        with np.load(fa) as za, np.load(fb) as zb:
            for k in sorted(set(za.files) | set(zb.files)):
                if k not in za.files or k not in zb.files or za[k].shape != zb[k].shape:
                    print(f"{fa.relative_to(a)}:{k}: shape or presence differs")
                    worst = np.inf
                    continue
                x, y = za[k], zb[k]
                if x.dtype.kind not in "fc":
                    if not np.array_equal(x, y):
                        print(f"{fa.relative_to(a)}:{k}: differs (non-float)")
                        worst = np.inf
                    continue
                scale = max(float(np.nanmax(np.abs(x), initial=0.0)), 1e-300)
                d = float(np.nanmax(np.abs(x - y), initial=0.0)) / scale
                if d > 0:
                    print(f"{fa.relative_to(a)}:{k}: max relative difference {d:.3e}")
                worst = max(worst, d)
    print(f"worst relative difference {worst:.3e}")
    return 0 if worst == 0 else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.devtools.equiv", description=__doc__.splitlines()[0])
    ap.add_argument("--record", action="store_true", help="write the digests instead of checking them")
    ap.add_argument("--only", default=None, help="comma-separated scenario names")
    ap.add_argument("--path", choices=PATHS, default=None, help="one path only")
    ap.add_argument("--exclude", default="", help="comma-separated NAME/PATH runs to leave out")
    ap.add_argument("--keep", default=None, help="keep the run folders under this folder")
    ap.add_argument("--jobs", type=int, default=2, help="runs at once (default 2)")
    ap.add_argument("--compare", nargs=2, metavar=("DIR_A", "DIR_B"), help="compare two kept sets")
    args = ap.parse_args(argv)
    if args.compare:
        return compare_dirs(Path(args.compare[0]), Path(args.compare[1]))
    names = scenario_names()
    if args.only:
        wanted = args.only.split(",")
        unknown = sorted(set(wanted) - set(names))
        if unknown:
            print(f"equiv: unknown scenario(s) {', '.join(unknown)}", file=sys.stderr)
            return 2
        names = wanted
    paths = [args.path] if args.path else list(PATHS)
    recorded = json.loads(DIGESTS.read_text()) if DIGESTS.is_file() else {}
    excluded = set(filter(None, args.exclude.split(",")))
    runs = [(n, p) for n in names for p in paths if f"{n}/{p}" not in excluded]
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hil-equiv-"))
    t0 = time.monotonic()

    def job(np_):
        n, p = np_
        return n, p, *run_one(n, p, base / f"{n}-{p}")

    bad = 0
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for n, p, got, err in pool.map(job, runs):
            key = f"{n}/{p}"
            if err:
                print(f"{key}: failed: {err}")
                bad += 1
                continue
            if args.record:
                recorded[key] = got
                print(f"{key}: recorded {len(got)} digests")
                continue
            if key not in recorded:
                print(f"{key}: no recorded digests")
                bad += 1
                continue
            if key in TOLERANT:
                d = diff_numbers(recorded[key], got)
                print(
                    f"{key}: "
                    + ("within tolerance" if not d else f"DIFFERS beyond tolerance in {', '.join(d)}")
                )
            else:
                d = diff(recorded[key], got)
                print(f"{key}: " + ("same" if not d else f"DIFFERS in {', '.join(d)}"))
            bad += bool(d)
    if args.record:
        DIGESTS.write_text(json.dumps(recorded, indent=1, sort_keys=True) + "\n")
    print(f"equiv: {len(runs) - bad} of {len(runs)} same, {time.monotonic() - t0:.0f} s")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
