"""Stable-Baselines3 PPO on gridnav's envs (gridnav.sb3.GridNavVecEnv), with
SB3's VecMonitor for the episode statistics.

    python examples/python/sb3_ppo.py --num-envs 16 --total-timesteps 50000
"""

import argparse

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor

from gridnav.sb3 import GridNavVecEnv


def main(num_envs: int, total_timesteps: int, backend: str, seed: int) -> PPO:
    torch.set_num_threads(1)  # small networks run fastest on one thread
    env = VecMonitor(
        GridNavVecEnv(num_envs, preset="smoke", env={"max_steps": 64, "rays": 4}, backend=backend, seed=seed)
    )
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=256, n_epochs=4, learning_rate=3e-3, seed=seed, device="cpu", verbose=1)
    model.learn(total_timesteps=total_timesteps)
    returns = [ep["r"] for ep in model.ep_info_buffer]
    print(f"mean return of the last {len(returns)} episodes: {np.mean(returns):.2f}")
    env.close()
    return model


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--total-timesteps", type=int, default=50_000)
    p.add_argument("--backend", default="auto", help="auto, cpu, vulkan, ...")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    main(a.num_envs, a.total_timesteps, a.backend, a.seed)
