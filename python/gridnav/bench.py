"""``python -m gridnav.bench``: the speed of ``GridNavVectorEnv.step`` at N
envs against the raw engine's env-only rate (the ``env_step`` kernel as
``gridnav bench`` times it, 128 steps a dispatch, and the same kernel one step
a dispatch, as the vector env runs it) and against Gymnasium's SyncVectorEnv
and AsyncVectorEnv over MiniGrid's ``MiniGrid-Empty-16x16-v0``.

Env steps per second, all envs together; random actions, seeded. The
gridnav figures are medians of --rounds rounds, each measuring all three in
turn, so that a machine shared with other work loads them alike. A
benchmark, not a test: the numbers depend on the machine.
"""

from __future__ import annotations

import argparse
import gc
import json
import multiprocessing
import os
import time

import numpy as np

import gridnav
from gridnav import _core

# Private memory of one AsyncVectorEnv worker over MiniGrid-Empty-16x16 (its
# unshared pages, measured at 512 workers on Linux; rounded up).
ASYNC_MIB_PER_ENV = 8


def vector_rate(env, steps: int, seed: int = 0) -> tuple[float, float]:
    """(env steps per second over all `steps`, and at the median step's time)."""
    rng = np.random.default_rng(seed)
    n = env.num_envs
    actions = rng.integers(0, env.single_action_space.n, size=(steps + 2, n))
    env.reset(seed=seed)
    for a in actions[:2]:  # warm-up
        env.step(a)
    times = np.empty(steps)
    start = time.perf_counter()
    for i, a in enumerate(actions[2:]):
        t = time.perf_counter()
        env.step(a)
        times[i] = time.perf_counter() - t
    return steps * n / (time.perf_counter() - start), n / float(np.median(times))


def minigrid_envs(n: int, asynchronous: bool):
    import gymnasium as gym
    import minigrid  # noqa: F401  (registers the MiniGrid envs)
    from minigrid.wrappers import ImgObsWrapper

    def make():
        return ImgObsWrapper(gym.make("MiniGrid-Empty-16x16-v0"))

    if not asynchronous:
        return gym.vector.SyncVectorEnv([make for _ in range(n)])
    # One process per env, forked from a small server that has imported
    # Gymnasium and MiniGrid, not from this process (whose heap, the sync
    # envs' included, every child's garbage collector would copy).
    multiprocessing.set_forkserver_preload(["gymnasium", "minigrid", "numpy"])
    return gym.vector.AsyncVectorEnv([make for _ in range(n)], context="forkserver")


def check_memory(n: int) -> None:
    """Refuses an AsyncVectorEnv of `n` processes that would take more than
    half the memory available (about ASYNC_MIB_PER_ENV each, measured here)."""
    with open("/proc/meminfo") as f:
        avail = next(int(line.split()[1]) for line in f if line.startswith("MemAvailable:")) // 1024
    if n * ASYNC_MIB_PER_ENV > avail // 2:
        raise SystemExit(
            f"--async-envs {n} needs about {n * ASYNC_MIB_PER_ENV} MiB ({ASYNC_MIB_PER_ENV} MiB a process), "
            f"more than half of the {avail} MiB available: at most {avail // 2 // ASYNC_MIB_PER_ENV}"
        )


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(prog="python -m gridnav.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--steps", type=int, default=1000,
                   help="steps timed per measurement (the default, max_steps, includes one reset of every env)")
    p.add_argument("--rounds", type=int, default=3, help="rounds of the gridnav measurements (medians)")
    p.add_argument("--preset", default="default", help="gridnav's env (the default: 16x16 random map, 8 rays)")
    p.add_argument("--backend", default="cpu", help="gridnav's backend: cpu, vulkan, auto, ...")
    p.add_argument("--adapter", default=None, help="an adapter's name (a substring), as gridnav's --adapter")
    p.add_argument("--adapter-index", type=int, default=None,
                   help="adapter I of gridnav.adapters() (`gridnav adapters`), as gridnav's --adapter-index")
    p.add_argument("--minigrid-steps", type=int, default=5, help="steps timed for the MiniGrid baselines")
    p.add_argument("--async-envs", type=int, default=None,
                   help="AsyncVectorEnv's env count (one process each; default --num-envs)")
    p.add_argument("--no-minigrid", action="store_true", help="skip the MiniGrid baselines")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    a = p.parse_args(argv)
    n = a.num_envs
    out: dict = {"num_envs": n, "preset": a.preset, "backend": a.backend}

    where = {"backend": a.backend, "adapter": a.adapter, "adapter_index": a.adapter_index}
    env = gridnav.GridNavVectorEnv(n, preset=a.preset, **where)
    rounds: dict[str, list[float]] = {"kernel": [], "wall": [], "kernel_1": [], "vector": [], "vector_median": []}
    for r in range(max(a.rounds, 1)):
        kernel, wall, engine = _core.raw_env_rate(n, 128, 3, preset=a.preset, **where)
        kernel_1, _, _ = _core.raw_env_rate(n, 1, 31, preset=a.preset, **where)
        rounds["kernel"].append(kernel)
        rounds["wall"].append(wall)
        rounds["kernel_1"].append(kernel_1)
        vec, vec_median = vector_rate(env, a.steps, seed=r)
        rounds["vector"].append(vec)
        rounds["vector_median"].append(vec_median)
    env.close()
    kernel, wall, kernel_1, vec, vec_median = (
        float(np.median(rounds[k])) for k in ("kernel", "wall", "kernel_1", "vector", "vector_median")
    )
    out["engine"] = engine
    out["raw_env_kernel_sps"] = kernel
    out["raw_env_call_sps"] = wall
    out["raw_env_kernel_1step_sps"] = kernel_1
    out["gridnav_vector_env_sps"] = vec
    out["gridnav_vector_env_median_step_sps"] = vec_median
    out["overhead_vs_raw_kernel"] = kernel / vec - 1
    # Like for like: the kernel's median one-step dispatch against the median step.
    out["overhead_vs_1step_kernel"] = kernel_1 / vec_median - 1
    if not a.no_minigrid:
        sync = minigrid_envs(n, asynchronous=False)
        out["minigrid_sync_sps"] = vector_rate(sync, a.minigrid_steps)[0]
        sync.close()
        del sync
        gc.collect()
        na = a.async_envs or n
        if os.path.exists("/proc/meminfo"):
            check_memory(na)
        asy = minigrid_envs(na, asynchronous=True)
        out["minigrid_async_envs"] = na
        out["minigrid_async_sps"] = vector_rate(asy, a.minigrid_steps)[0]
        asy.close()
        out["speedup_vs_sync"] = out["gridnav_vector_env_sps"] / out["minigrid_sync_sps"]
        out["speedup_vs_async"] = out["gridnav_vector_env_sps"] / out["minigrid_async_sps"]
    if a.json:
        print(json.dumps(out))
    else:
        print(f"gridnav {gridnav.__version__}, {n} envs, preset {a.preset}, on {engine}")
        print(f"  raw engine, env_step kernel:       {kernel:14,.0f} env steps/s")
        print(f"  raw engine, whole env_step call:   {wall:14,.0f} env steps/s (with transfers)")
        print(f"  raw engine, kernel, 1 step/call:   {kernel_1:14,.0f} env steps/s")
        print(f"  GridNavVectorEnv.step:             {vec:14,.0f} env steps/s"
              f" ({out['overhead_vs_raw_kernel']:+.0%} time per step over the kernel)")
        print(f"  GridNavVectorEnv.step, median step:{vec_median:14,.0f} env steps/s"
              f" ({out['overhead_vs_1step_kernel']:+.0%} time over the kernel's 1 step/call)")
        if not a.no_minigrid:
            print(f"  MiniGrid-Empty-16x16, SyncVectorEnv ({n}):  {out['minigrid_sync_sps']:10,.0f} env steps/s"
                  f" (gridnav {out['speedup_vs_sync']:,.0f}x)")
            print(f"  MiniGrid-Empty-16x16, AsyncVectorEnv ({out['minigrid_async_envs']}): {out['minigrid_async_sps']:10,.0f} env steps/s"
                  f" (gridnav {out['speedup_vs_async']:,.0f}x)")
    return out


if __name__ == "__main__":
    main()
