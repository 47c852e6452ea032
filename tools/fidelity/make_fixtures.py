"""Gymnasium's own figures for LunarLander-v3, the reference of tests/env.rs's fidelity tests.

Run through tools/fidelity/run.sh, which makes the pinned venv (requirements.txt beside this
file). The Rust tests never run Python: they read the committed tests/fixtures/gymnasium_lunar.json.

For each policy (Gymnasium's `heuristic` on the discrete and the continuous lander, uniform random
discrete actions) over seeds 0..N-1: the mean and standard deviation of the episode return and of
the episode length, and how the episodes ended (came to rest: +100; crashed or left the screen:
-100; cut at 1000 steps). The tests size their bars from these standard deviations.
"""
import argparse
import json
import math
import os

import gymnasium as gym
import numpy as np
from gymnasium.envs.box2d.lunar_lander import heuristic

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
OUT = os.path.join(ROOT, "tests", "fixtures", "gymnasium_lunar.json")
ENV_ID = "LunarLander-v3"
RANDOM_ACTION_SEED = 12345


def episode(env, seed, policy):
    obs, _ = env.reset(seed=seed)
    ret, length = 0.0, 0
    while True:
        obs, reward, terminated, truncated, _ = env.step(policy(env, obs))
        ret += float(reward)
        length += 1
        if terminated:
            # The env ends an episode with exactly +100 (at rest) or -100 (crash, off screen).
            return ret, length, "landed" if reward == 100 else "crashed_or_out"
        if truncated:
            return ret, length, "time_limit"


def summary(results):
    returns = np.array([r for r, _, _ in results], dtype=np.float64)
    lengths = np.array([n for _, n, _ in results], dtype=np.float64)
    n = len(results)
    outcomes = {k: sum(1 for _, _, o in results if o == k) for k in ("landed", "crashed_or_out", "time_limit")}
    # Population standard deviations (ddof 0), as the Rust side computes them.
    return {
        "episodes": n,
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "length_mean": float(lengths.mean()),
        "length_std": float(lengths.std()),
        "outcomes": outcomes,
        "share_200": float((returns >= 200).mean()),
    }


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=1000)
    args = parser.parse_args()
    seeds = range(args.episodes)
    out = {
        "about": (
            f"Gymnasium {gym.__version__} {ENV_ID} figures over seeds 0..{args.episodes - 1}, written by "
            "tools/fidelity/make_fixtures.py: the reference of tests/env.rs's fidelity tests"
        ),
        "gymnasium": gym.__version__,
    }
    for name, kwargs in (("heuristic_discrete", {}), ("heuristic_continuous", {"continuous": True})):
        env = gym.make(ENV_ID, **kwargs)
        out[name] = summary([episode(env, s, heuristic) for s in seeds])
        env.close()
    env = gym.make(ENV_ID)
    env.action_space.seed(RANDOM_ACTION_SEED)
    out["random_discrete"] = summary([episode(env, s, lambda e, _obs: e.action_space.sample()) for s in seeds])
    env.close()
    with open(OUT, "w") as f:
        json.dump(out, f, indent=2)
        f.write("\n")
    for k in ("heuristic_discrete", "heuristic_continuous", "random_discrete"):
        s = out[k]
        se = s["return_std"] / math.sqrt(s["episodes"])
        print(f"{k}: return {s['return_mean']:.1f} (sd {s['return_std']:.1f}, se {se:.2f}), "
              f"length {s['length_mean']:.1f} (sd {s['length_std']:.1f}), outcomes {s['outcomes']}")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
