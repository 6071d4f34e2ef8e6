"""`hil sweep SPEC.toml [--out DIR | --resume DIR] [--backend pool|ray] [--workers N] [--ray-address ADDR]`
and `hil sweep SPEC.toml --replay K --out DIR`.

Runs a sweep (hil.sweeps: the spec format in docs/sweeps.md) into DIR (default runs/sweep-<name>): the
ledger (ledger.sqlite, one row per run, committed as each run ends), rows.parquet, rows.csv, report.md and
its PNGs, with a progress line on stderr. --resume DIR finishes an interrupted sweep (only the missing
runs); --replay K flies run K alone and writes its full run folder. A bad spec, path or value: one line
(UserError) before any run.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from hil.errors import UserError
from hil.sweeps.campaign import replay, run_sweep
from hil.sweeps.report import summary
from hil.sweeps.spec import SpecError, load_spec


def add_backend_args(ap: argparse.ArgumentParser) -> None:
    """--backend, --workers, --ray-address, --ray-ship-code (shared with `hil tune`)."""
    ap.add_argument("--backend", choices=["pool", "ray"], default="pool",
                    help="pool: processes on this machine (default); ray: a local Ray instance")  # fmt: skip
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="worker processes (default: the machine's cores; 0: in this process)")  # fmt: skip
    ap.add_argument("--ray-address", default=None, help="join this Ray cluster (implies --backend ray)")
    ap.add_argument("--ray-ship-code", action="store_true",
                    help="send the project's packages with the job (runtime_env py_modules)")  # fmt: skip


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hil sweep", description="Monte Carlo sweeps over scenario values")
    ap.add_argument("spec", help="sweep spec (.toml; see docs/sweeps.md and hil/sweeps/*.toml)")
    ap.add_argument("--out", default=None, help="sweep folder (default runs/sweep-<name>)")
    ap.add_argument("--resume", default=None, metavar="DIR", help="finish the interrupted sweep in DIR")
    ap.add_argument("--replay", type=int, default=None, metavar="K", help="fly run K alone (full run folder)")
    ap.add_argument("--no-progress", action="store_true", help="no progress line")
    add_backend_args(ap)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        spec = load_spec(args.spec)
        if args.replay is not None:
            out = Path(args.out or f"runs/{spec.name}-run{args.replay:05d}")
            print(replay(spec, args.replay, out))
            return 0
        if args.resume and args.out and Path(args.resume) != Path(args.out):
            raise UserError("give --resume DIR or --out DIR, not both")
        out = Path(args.resume or args.out or f"runs/sweep-{spec.name}")
        if args.resume and not (out / "ledger.sqlite").is_file():
            raise UserError(f"--resume {out}: no ledger.sqlite there")
        rows = run_sweep(spec, out, args.backend, args.workers, resume=bool(args.resume),
                         address=args.ray_address, progress=not args.no_progress,
                         ship_code=args.ray_ship_code)  # fmt: skip
    except SpecError as e:
        raise UserError(str(e)) from None
    s = summary(rows)
    lo, hi = s["ci95"]
    print(
        f"hil sweep: {spec.name}: {s['runs']} runs, {s['ok']} ok, {s['failed']} failed, {s['diverged']} "
        f"diverged, {s['error']} error; pass rate {100 * s['pass_rate']:.1f} % (95 % {100 * lo:.1f}-"
        f"{100 * hi:.1f} %); {out}/report.md"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
