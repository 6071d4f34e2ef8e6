"""`hil tune SPEC.toml [--out DIR] [--backend pool|ray] [--workers N] [--ray-address ADDR]`: tune a
controller's gains with Optuna over sampled scenarios (hil.sweeps.tune; the spec in docs/sweeps.md), then
compare them with the defaults on held-out samples. DIR (default runs/tune-<name>) holds the study
(study.db: run the command again to resume it), tuned.params.json (the autopilot's --params file),
holdout.csv and report.md. A bad spec: one line (UserError) before any run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.commands.sweep import add_backend_args
from hil.errors import UserError
from hil.sweeps.spec import SpecError, load_spec
from hil.sweeps.tune import run_tune


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hil tune", description="tune controller gains with Optuna")
    ap.add_argument("spec", help="tune spec (.toml: a sweep spec with a [tune] table)")
    ap.add_argument("--out", default=None, help="study folder (default runs/tune-<name>; resumed if there)")
    ap.add_argument("--quiet", action="store_true", help="no per-batch progress lines")
    add_backend_args(ap)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        spec = load_spec(args.spec)
        out = Path(args.out or f"runs/tune-{spec.name}")
        r = run_tune(spec, out, args.backend, args.workers, args.ray_address, progress=not args.quiet,
                     ship_code=args.ray_ship_code)  # fmt: skip
    except SpecError as e:
        raise UserError(str(e)) from None
    print(
        f"hil tune: {spec.name}: training objective {r['train_objective_defaults']:.6g} (defaults) -> "
        f"{r['train_objective_tuned']:.6g} (tuned, {r['trials']} trials); held out "
        f"{r['holdout_objective_defaults']:.6g} -> {r['holdout_objective_tuned']:.6g}, tuned better on "
        f"{r['holdout_tuned_better']} of {r['holdout_runs']} runs; {out}/tuned.params.json, {out}/report.md"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
