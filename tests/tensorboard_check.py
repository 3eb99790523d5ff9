"""Checks run directories' TensorBoard event files against their metrics.jsonl.

Usage: python tensorboard_check.py RUN_DIR...

Reads each directory with TensorBoard's own EventAccumulator (which checks
every record's CRC) and requires, for every metric of metrics.jsonl, one
scalar per row where the metric is not null: tag charts/NAME or losses/NAME,
step = the row's env_steps, value = the row's value rounded to float32.
Prints one line per directory; exits 1 with the mismatches otherwise.
"""

import json
import sys
from pathlib import Path

import numpy as np
from tensorboard.backend.event_processing import event_accumulator

LOSSES = {
    "actor_loss",
    "critic_loss",
    "entropy",
    "approx_kl",
    "clip_frac",
    "explained_variance",
    "grad_norm",
}


def tag(name):
    return ("losses/" if name in LOSSES else "charts/") + name


def check(run_dir):
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    if not rows:
        return [f"{run_dir}: metrics.jsonl has no rows"], 0
    acc = event_accumulator.EventAccumulator(
        str(run_dir), size_guidance={event_accumulator.SCALARS: 0}
    )
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    names = list(rows[0].keys())
    expected_tags = {tag(n) for n in names if any(r[n] is not None for r in rows)}
    errors = []
    if tags != expected_tags:
        errors.append(
            f"{run_dir}: tags {sorted(tags)} != metrics {sorted(expected_tags)}"
        )
    scalars = 0
    for name in names:
        want = [(r["env_steps"], r[name]) for r in rows if r[name] is not None]
        if not want:
            continue
        got = acc.Scalars(tag(name)) if tag(name) in tags else []
        scalars += len(got)
        if [e.step for e in got] != [s for s, _ in want]:
            errors.append(
                f"{run_dir}: {tag(name)} steps {[e.step for e in got]} != env_steps {[s for s, _ in want]}"
            )
            continue
        for e, (step, v) in zip(got, want):
            # simple_value is a float32: the row's value rounded to one.
            if e.value != float(np.float32(v)):
                errors.append(
                    f"{run_dir}: {tag(name)} at step {step} is {e.value!r}, metrics.jsonl has {v!r}"
                )
    return errors, scalars


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    failed = False
    for arg in sys.argv[1:]:
        errors, scalars = check(Path(arg))
        for e in errors:
            print(e)
        failed |= bool(errors)
        if not errors:
            print(f"{arg}: {scalars} scalars match metrics.jsonl")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
