"""A gridnav training run from Python, its learning curve drawn with
matplotlib as the updates come in.

    python examples/python/run_plot.py --preset smoke --out runs/py-smoke
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import gridnav  # noqa: E402


def main(preset: str, out: str, backend: str, updates: int | None) -> Path:
    run = gridnav.Run(
        preset=preset, out=out, backend=backend, set={"train.updates": updates} if updates else None
    )
    print(run.start_line)
    steps, returns = [], []
    for m in run:
        print(f"update {m['update']:4d}  env steps {m['env_steps']:10d}  mean return {m['mean_return']}")
        if m["mean_return"] is not None:
            steps.append(m["env_steps"])
            returns.append(m["mean_return"])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(steps, returns, marker="o")
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean episode return")
    ax.set_title(f"gridnav {preset}: {run.summary()['updates']} updates")
    path = Path(run.dir) / "python-curve.png"
    fig.savefig(path, dpi=100)
    print(f"curve in {path}; checkpoint {run.summary()['checkpoint']}")
    return path


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="smoke")
    p.add_argument("--out", default=None)
    p.add_argument("--backend", default="auto")
    p.add_argument("--updates", type=int, default=None)
    a = p.parse_args()
    main(a.preset, a.out, a.backend, a.updates)
