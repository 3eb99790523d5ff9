"""The learning statistics of docs/paper.md, from run directories' metrics.jsonl.

python3 scripts/paper_stats.py [--per-episode] RUN_DIR [RUN_DIR ...]

One point per update that ended an episode (its mean return); a rolling median
over 51 such points, centred; the final level is the median of that rolling
median over the last 10 % of the points; learning starts at the first point
where it reaches 10 % of the final level and the plateau at the first where it
reaches 90 % (both as episode counts, the first uncounted episode left out).
Also the final entropy and the run's largest per-update return.

--per-episode, for runs of many envs (hundreds of episodes an update): one
point per episode, at the mean return of the update it ended in, and the
level is the last update's mean return instead.
"""

import json
import statistics
import sys


def rows(run_dir, per_episode=False):
    """(mean return, episodes counted so far) points, and the last entropy."""
    points, episodes, entropy = [], 0, None
    with open(f"{run_dir}/metrics.jsonl") as f:
        for line in f:
            r = json.loads(line)
            entropy = r["entropy"]
            if not r["episodes"] or r["mean_return"] is None:
                continue
            if per_episode:
                for _ in range(r["episodes"]):
                    episodes += 1
                    points.append((r["mean_return"], episodes))
            else:
                episodes += r["episodes"]
                points.append((r["mean_return"], episodes))
    return points, entropy


def rolling_median(x, window=51):
    h = window // 2
    return [statistics.median(x[max(0, i - h) : i + h + 1]) for i in range(len(x))]


def stats(run_dir, per_episode=False):
    points, entropy = rows(run_dir, per_episode)
    returns = [r for r, _ in points]
    med = rolling_median(returns)
    if per_episode:
        final = returns[-1]
    else:
        final = statistics.median(med[-(len(med) // 10) :])

    def first(level):
        if final <= 0:
            return None
        return next((points[i][1] for i, v in enumerate(med) if v >= level * final), None)

    top = max(range(len(returns)), key=lambda i: returns[i])
    return {
        ("last level" if per_episode else "final level"): round(final, 1),
        "learning starts": first(0.1),
        "90 % reached": first(0.9),
        "final entropy": round(entropy, 4),
        "largest return": f"{returns[top]:.0f} (episode {points[top][1]})",
    }


if __name__ == "__main__":
    per_episode = "--per-episode" in sys.argv[1:]
    for run in (a for a in sys.argv[1:] if a != "--per-episode"):
        print(run, stats(run, per_episode))
