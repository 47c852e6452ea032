"""Flights of the same policies in Gymnasium's LunarLander-v3 and in Lunar Lab's env, side by side.

Run through tools/gym_compare/run.sh, which makes the pinned venv (requirements.txt beside this
file). The Rust tests never run Python.

    run.sh [--episodes 100] [--first-seed 0] [--lunar target/release/lunar]

Two policies fly one episode per seed in both envs:
  * the heuristic: Gymnasium's own `heuristic` there, `lunar demos record --expert heuristic` here;
  * the Stable-Baselines3 PPO trained in Gymnasium (tests/fixtures/sb3/ppo_trained.zip), greedy:
    its MLP is evaluated with numpy from the zip's weights (no torch needed), here through
    `lunar demos record --expert <zip>`.

The two envs draw their terrains and initial pushes from different RNGs, so seed i is not the same
flight in both: the script compares distributions (mean ± standard error of return and length)
and outcome shares (landed / crashed / out of bounds / time limit), and checks the bars
"mean length within 5 %, mean return within 3 % of Gymnasium's".

A third column flies Gymnasium's env unchanged (Box2D physics) but draws its random numbers
from Lunar Lab's generator (LabRng below): seed i is then the same terrain, initial push and
engine dispersion in both envs, and only the physics differs. The heuristic's spread over
terrains is wide (standard error of the mean length ~14 steps over 100 seeds), so this column
separates what the physics changes from what another sample of terrains changes.
"""
import argparse
import io
import json
import math
import os
import pickle
import re
import subprocess
import sys
import tempfile
import zipfile

import gymnasium as gym
import numpy as np
from gymnasium.envs.box2d.lunar_lander import LunarLander, heuristic

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
PPO_ZIP = os.path.join(ROOT, "tests", "fixtures", "sb3", "ppo_trained.zip")
OUTCOMES = ("Landed", "Crashed", "OutOfBounds", "TimeLimit")
LENGTH_BAR = 0.05
RETURN_BAR = 0.03


# ---------------------------------------------------------------------------------------------
# The SB3 policy without torch


class _TorchUnpickler(pickle.Unpickler):
    """Reads the state dict of a `torch.save` archive: tensors rebuilt as numpy arrays from the
    archive's raw storages (little-endian float32, the only kind SB3's MLP policies hold)."""

    def __init__(self, data, archive, prefix):
        super().__init__(data)
        self.archive = archive
        self.prefix = prefix

    def find_class(self, module, name):
        if module == "collections" and name == "OrderedDict":
            import collections

            return collections.OrderedDict
        if module == "torch._utils" and name == "_rebuild_tensor_v2":
            return self._rebuild_tensor
        if module == "torch" and name == "FloatStorage":
            return np.float32
        raise pickle.UnpicklingError(f"unexpected global {module}.{name} in the policy")

    def persistent_load(self, pid):
        _, dtype, key, _location, numel = pid
        raw = self.archive.read(f"{self.prefix}/data/{key}")
        return np.frombuffer(raw, dtype=np.dtype(dtype).newbyteorder("<"), count=numel)

    @staticmethod
    def _rebuild_tensor(storage, offset, size, stride, *_):
        item = storage.itemsize
        return np.lib.stride_tricks.as_strided(
            storage[offset:], shape=tuple(size), strides=tuple(s * item for s in stride)
        ).copy()


def load_sb3_ppo(path):
    """The greedy policy of a discrete SB3 PPO with the default MLP (tanh, shared nothing)."""
    with zipfile.ZipFile(path) as outer:
        inner = zipfile.ZipFile(io.BytesIO(outer.read("policy.pth")))
    pkl = next(n for n in inner.namelist() if n.endswith("/data.pkl"))
    prefix = pkl[: -len("/data.pkl")]
    state = _TorchUnpickler(io.BytesIO(inner.read(pkl)), inner, prefix).load()
    layers = []
    i = 0
    while f"mlp_extractor.policy_net.{i}.weight" in state:
        layers.append((state[f"mlp_extractor.policy_net.{i}.weight"], state[f"mlp_extractor.policy_net.{i}.bias"]))
        i += 2
    head = (state["action_net.weight"], state["action_net.bias"])

    def act(obs):
        x = np.asarray(obs, dtype=np.float32)
        for w, b in layers:
            x = np.tanh(w @ x + b)
        return int(np.argmax(head[0] @ x + head[1]))

    return act


# ---------------------------------------------------------------------------------------------
# Gymnasium, and Gymnasium drawing from Lunar Lab's random stream

MASK = (1 << 64) - 1


def _splitmix64(x):
    x = (x + 0x9E3779B97F4A7C15) & MASK
    z = x
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return x, z ^ (z >> 31)


def _rotl(x, k):
    return ((x << k) | (x >> (64 - k))) & MASK


class LabRng:
    """Lunar Lab's episode RNG (src/rng.rs: xoshiro256++ seeded by SplitMix64), with the one
    numpy `Generator` method LunarLander draws from, so Box2D's env can fly Lunar Lab's seeds:
    the same terrain, initial push and engine dispersion, drawn in the same order."""

    def __init__(self, seed):
        x, self.s = seed & MASK, []
        for _ in range(4):
            x, z = _splitmix64(x)
            self.s.append(z)

    def _next(self):
        s = self.s
        result = (_rotl((s[0] + s[3]) & MASK, 23) + s[0]) & MASK
        t = (s[1] << 17) & MASK
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = _rotl(s[3], 45)
        return result

    def _uniform(self, lo, hi):
        x = lo + (hi - lo) * ((self._next() >> 11) * (1.0 / (1 << 53)))
        return np.nextafter(hi, lo) if x >= hi and hi > lo else x

    def uniform(self, low=0.0, high=1.0, size=None):
        if size is None:
            return self._uniform(low, high)
        n = int(np.prod(size))
        return np.array([self._uniform(low, high) for _ in range(n)]).reshape(size)


class LabSeededLander(LunarLander):
    """Gymnasium's LunarLander (Box2D physics, unchanged) whose random numbers come from LabRng."""

    @property
    def np_random(self):
        return self._lab_rng

    @np_random.setter
    def np_random(self, value):
        pass

    def reset(self, *, seed=None, options=None):
        self._lab_rng = LabRng(seed)
        return super().reset(seed=seed, options=options)


def make_env(rng):
    if rng == "numpy":
        return gym.make("LunarLander-v3")
    return gym.wrappers.TimeLimit(LabSeededLander(), max_episode_steps=1000)


def gym_episodes(policy, seeds, rng="numpy"):
    """(return, length, outcome) per seed in Gymnasium's LunarLander-v3 (gym.make: time limit
    1000); rng "lab" draws terrain, push and dispersion from Lunar Lab's stream instead."""
    env = make_env(rng)
    out = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        ret, length = 0.0, 0
        while True:
            obs, reward, terminated, truncated, _ = env.step(policy(env.unwrapped, obs))
            ret += float(reward)
            length += 1
            if terminated or truncated:
                lander = env.unwrapped
                if terminated and not lander.lander.awake:
                    outcome = "Landed"
                elif terminated and abs(obs[0]) >= 1.0 and not lander.game_over:
                    outcome = "OutOfBounds"
                elif terminated:
                    outcome = "Crashed"
                else:
                    outcome = "TimeLimit"
                out.append((ret, length, outcome))
                break
    env.close()
    return out


# ---------------------------------------------------------------------------------------------
# Lunar Lab, through its CLI


LINE = re.compile(r"^\s*\d+\s+\S+\s+seed\s+(\d+)\s+return\s+(-?[\d.]+)\s+(\d+) steps .*\s(Landed|Crashed|OutOfBounds|TimeLimit)\s*$")


def lunar_episodes(lunar, expert, seeds):
    """(return, length, outcome) per seed in Lunar Lab's env: `lunar demos record` flies the expert
    once per seed and `lunar demos info` prints each flight's return, steps and outcome."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "flights.safetensors")
        subprocess.run(
            [lunar, "demos", "record", "--expert", expert, "--episodes", str(len(seeds)),
             "--first-seed", str(seeds[0]), "--out", path],
            check=True, stdout=subprocess.DEVNULL,
        )
        info = subprocess.run([lunar, "demos", "info", "--demos", path], check=True, capture_output=True, text=True).stdout
    by_seed = {}
    for line in info.splitlines():
        m = LINE.match(line)
        if m:
            by_seed[int(m.group(1))] = (float(m.group(2)), int(m.group(3)), m.group(4))
    missing = [s for s in seeds if s not in by_seed]
    if missing:
        sys.exit(f"`lunar demos info` printed no flight for seeds {missing[:5]}...")
    return [by_seed[s] for s in seeds]


# ---------------------------------------------------------------------------------------------


def summary(episodes):
    r = np.array([e[0] for e in episodes])
    l = np.array([e[1] for e in episodes], dtype=float)
    n = len(episodes)
    share = {o: sum(e[2] == o for e in episodes) / n for o in OUTCOMES}
    landed = [e[1] for e in episodes if e[2] == "Landed"]
    return {
        "n": n,
        "return": (r.mean(), r.std(ddof=1) / math.sqrt(n)),
        "length": (l.mean(), l.std(ddof=1) / math.sqrt(n)),
        "landed_length": float(np.mean(landed)) if landed else float("nan"),
        "outcomes": share,
    }


def report(name, gym_s, same_s, lab_s):
    """Prints the three columns; true when Lunar Lab meets the bars against Gymnasium's seeds."""
    ok = True
    print(f"\n{name}  ({gym_s['n']} episodes each)")
    print(f"  {'':22} {'Gymnasium':>16} {'Lunar Lab':>16} {'ratio':>6}  {'bar':8} {'Box2D, Lab seeds':>17} {'ratio':>6}")
    for key, bar in (("return", RETURN_BAR), ("length", LENGTH_BAR)):
        (g, gse), (o, ose), (b, bse) = gym_s[key], lab_s[key], same_s[key]
        ratio = o / g
        passed = abs(ratio - 1.0) <= bar
        ok &= passed
        verdict = f"±{bar:.0%} {'ok' if passed else 'FAIL'}"
        print(f"  mean {key:17} {g:7.1f} ± {gse:5.1f}  {o:7.1f} ± {ose:5.1f} {ratio:6.3f}  {verdict:8} {b:8.1f} ± {bse:5.1f} {o / b:6.3f}")
    print(f"  {'mean length, landed':22} {gym_s['landed_length']:16.1f} {lab_s['landed_length']:16.1f} {'':16} {same_s['landed_length']:17.1f}")
    for o in OUTCOMES:
        print(f"  {o:22} {gym_s['outcomes'][o]:15.0%} {lab_s['outcomes'][o]:16.0%} {'':16} {same_s['outcomes'][o]:16.0%}")
    return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--lunar", default=os.path.join(ROOT, "target", "release", "lunar"))
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))

    ppo = load_sb3_ppo(PPO_ZIP)
    runs = {
        "heuristic (discrete)": (lambda env, s: heuristic(env, s), "heuristic"),
        "SB3 PPO ppo_trained.zip (greedy)": (lambda env, s: ppo(s), PPO_ZIP),
    }
    ok = True
    figures = {}
    for name, (gym_policy, expert) in runs.items():
        gym_s = summary(gym_episodes(gym_policy, seeds))
        same_s = summary(gym_episodes(gym_policy, seeds, rng="lab"))
        lab_s = summary(lunar_episodes(args.lunar, expert, seeds))
        ok &= report(name, gym_s, same_s, lab_s)
        figures[name] = {"gymnasium": gym_s, "box2d_lab_seeds": same_s, "lunar_lab": lab_s}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=1)
    print("\nratio: Lunar Lab / Gymnasium; last ratio: Lunar Lab / Box2D on the same (Lab) seeds")
    print("all bars met" if ok else "some bars NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
