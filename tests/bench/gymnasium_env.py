"""Reference throughput: Gymnasium's LunarLander with uniform random actions, one process.

Prints one JSON line per mode so run.sh can compute ratios against Lunar Lab's figures measured in
the same run. Random actions come from a seeded numpy generator, as in Lunar Lab's benchmark.
"""
import json
import statistics
import sys
import time

import gymnasium as gym
import numpy as np


def steps_per_second(env_id, steps, seed):
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    continuous = env_id.startswith("LunarLanderContinuous")
    env.reset(seed=seed)
    episode = 0
    started = time.perf_counter()
    for _ in range(steps):
        action = rng.uniform(-1, 1, 2).astype(np.float32) if continuous else int(rng.integers(4))
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            episode += 1
            env.reset(seed=seed + episode)
    return steps / (time.perf_counter() - started)


def main():
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 50_000
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    for env_id, mode in (("LunarLander-v3", "discrete"), ("LunarLanderContinuous-v3", "continuous")):
        runs = [steps_per_second(env_id, steps, seed) for seed in range(repeats)]
        print(json.dumps({"engine": "gymnasium", "mode": mode, "median_steps_per_s": statistics.median(runs),
                          "runs": runs}))


if __name__ == "__main__":
    main()
