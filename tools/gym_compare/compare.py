"""Flights of the same policies in Gymnasium's LunarLander-v3 and in Lunar Lab's env, side by side.

Run through tools/gym_compare/run.sh, which makes the pinned venv (requirements.txt beside this
file). The Rust tests never run Python.

    run.sh [--episodes 100] [--first-seed 0] [--lunar target/release/lunar] [--json figures.json]
    run.sh --check-flag-rule [--episodes 100] [--first-seed 0]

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

A fourth column flies the same Box2D env on Lunar Lab's seeds with one change: the legs' contact
flag counts the leg's touching terrain edges (true while any touches), as Lunar Lab's does.
Gymnasium's ContactDetector sets the flag on any BeginContact and clears it on any EndContact of
the leg, so when a foot slides across the vertex between two terrain edges the flag clears while
the foot still rests on the other edge, and a policy that reads it believes itself airborne.
Per policy the script also prints when the first leg contact came, how long landed episodes took
from it to the end, and in how many Box2D flights the flag was false while a leg touched the
ground (Box2D's own `contact.touching`, read every step).

--check-flag-rule tries, in Box2D, the rule by which Lunar Lab's env computes Gymnasium's flag
(LegFlagRule below): step by step beside Gymnasium's flag, and as the flag the heuristic flies by.
"""
import argparse
import io
import json
import math
import os
import pickle
import re
import struct
import subprocess
import sys
import tempfile
import zipfile

import Box2D
import gymnasium as gym
import numpy as np
from gymnasium.envs.box2d import lunar_lander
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


class CountingContactDetector(lunar_lander.ContactDetector):
    """Gymnasium's ContactDetector, except that a leg's flag stays true while any of its contacts
    with the ground touches (Box2D calls BeginContact / EndContact once per fixture pair when it
    starts / stops touching, so the count is the number of touching terrain edges)."""

    def BeginContact(self, contact):
        super().BeginContact(contact)
        for leg in self.env.legs:
            if leg in (contact.fixtureA.body, contact.fixtureB.body):
                leg.touching_edges = getattr(leg, "touching_edges", 0) + 1

    def EndContact(self, contact):
        for leg in self.env.legs:
            if leg in (contact.fixtureA.body, contact.fixtureB.body):
                leg.touching_edges = getattr(leg, "touching_edges", 0) - 1
                leg.ground_contact = leg.touching_edges > 0


class LabSeededLander(LunarLander):
    """Gymnasium's LunarLander (Box2D physics, unchanged) whose random numbers come from LabRng;
    with `counted_leg_flag` its legs' contact flag counts touching edges (CountingContactDetector)."""

    def __init__(self, counted_leg_flag=False, **kwargs):
        super().__init__(**kwargs)
        self.counted_leg_flag = counted_leg_flag

    @property
    def np_random(self):
        return self._lab_rng

    @np_random.setter
    def np_random(self, value):
        pass

    def reset(self, *, seed=None, options=None):
        self._lab_rng = LabRng(seed)
        # reset() builds its listener from the module's name; swapped only for this call.
        builtin = lunar_lander.ContactDetector
        if self.counted_leg_flag:
            lunar_lander.ContactDetector = CountingContactDetector
        try:
            return super().reset(seed=seed, options=options)
        finally:
            lunar_lander.ContactDetector = builtin


def make_env(rng, counted_leg_flag=False):
    if rng == "numpy":
        return gym.make("LunarLander-v3")
    return gym.wrappers.TimeLimit(LabSeededLander(counted_leg_flag), max_episode_steps=1000)


class Flight:
    """One episode: return, length, outcome, step of the first leg contact (None if none), and
    (Box2D only) the steps on which a leg touched the ground while its flag was false, and how
    often a flag was cleared while its leg still touched: after touching two edges and leaving
    one ("two edges"), or on moving onto the next edge within one step ("next edge")."""

    def __init__(self, ret, length, outcome, first_contact, flag_lost=None, clears=None):
        self.ret, self.length, self.outcome = ret, length, outcome
        self.first_contact, self.flag_lost, self.clears = first_contact, flag_lost, clears


def touched_edges(lander, leg):
    """The moon's fixtures (by index) the leg has a touching Box2D contact with."""
    fixtures = list(lander.moon.fixtures)
    touched = set()
    for edge in leg.contacts:
        contact = edge.contact
        if contact.touching:
            fixture = contact.fixtureA if contact.fixtureA.body == lander.moon else contact.fixtureB
            touched.add(fixtures.index(fixture))
    return touched


def gym_episodes(policy, seeds, rng="numpy", counted_leg_flag=False):
    """One flight per seed in Gymnasium's LunarLander-v3 (gym.make: time limit 1000); rng "lab"
    draws terrain, push and dispersion from Lunar Lab's stream instead. Each flight: return,
    length, outcome, the step of the first leg contact (None if none), and how many steps a leg
    touched the ground while its flag said it did not."""
    env = make_env(rng, counted_leg_flag)
    out = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        lander = env.unwrapped
        ret, length, first_contact, flag_lost = 0.0, 0, None, 0
        clears = {"two edges": 0, "next edge": 0}
        before = [(False, set()), (False, set())]
        while True:
            obs, reward, terminated, truncated, _ = env.step(policy(lander, obs))
            ret += float(reward)
            length += 1
            if first_contact is None and (obs[6] or obs[7]):
                first_contact = length
            now = [(leg.ground_contact, touched_edges(lander, leg)) for leg in lander.legs]
            if any(edges and not flag for flag, edges in now):
                flag_lost += 1
            for (was_set, old), (flag, edges) in zip(before, now):
                if was_set and not flag and edges:
                    clears["two edges" if edges <= old else "next edge"] += 1
            before = now
            if terminated or truncated:
                if terminated and not lander.lander.awake:
                    outcome = "Landed"
                elif terminated and abs(obs[0]) >= 1.0 and not lander.game_over:
                    outcome = "OutOfBounds"
                elif terminated:
                    outcome = "Crashed"
                else:
                    outcome = "TimeLimit"
                out.append(Flight(ret, length, outcome, first_contact, flag_lost, clears))
                break
    env.close()
    return out


# ---------------------------------------------------------------------------------------------
# Lunar Lab's leg-flag rule, tried in Box2D (--check-flag-rule)

TOUCH_DISTANCE = 0.02  # two b2_polygonRadius skins


class LegFlagRule:
    """Lunar Lab's reading of Gymnasium's flag (src/env/physics.rs, LegFlags and update_leg_flags): at the
    start of a step, a leg touches an edge when their core shapes are closer than two skins; the
    flag clears when any touched edge is no longer touched, else it sets when a new one is."""

    def __init__(self):
        self.touched = [set(), set()]
        self.flag = [False, False]

    def update(self, lander):
        for k, leg in enumerate(lander.legs):
            now = {i for i, d in enumerate(core_distances(lander, leg)) if d < TOUCH_DISTANCE}
            if self.touched[k] - now:
                self.flag[k] = False
            elif now - self.touched[k]:
                self.flag[k] = True
            self.touched[k] = now


def core_distances(lander, leg):
    return [
        Box2D.b2Distance(shapeA=leg.fixtures[0].shape, shapeB=f.shape, transformA=leg.transform,
                         transformB=lander.moon.transform, useRadii=False).distance
        for f in lander.moon.fixtures
    ]


class HullOnlyContactDetector(lunar_lander.ContactDetector):
    def EndContact(self, contact):
        pass

    def BeginContact(self, contact):
        if self.env.lander in (contact.fixtureA.body, contact.fixtureB.body):
            self.env.game_over = True


class RuleFlagLander(LabSeededLander):
    """Box2D on Lunar Lab's seeds whose legs' flags come from LegFlagRule (Box2D's own
    callbacks leave them alone). Box2D's contacts are updated at the start of its step, on the
    positions the previous step left, which is where the rule looks."""

    def reset(self, *, seed=None, options=None):
        self.rule = LegFlagRule()
        builtin = lunar_lander.ContactDetector
        lunar_lander.ContactDetector = HullOnlyContactDetector
        try:
            return super().reset(seed=seed, options=options)
        finally:
            lunar_lander.ContactDetector = builtin

    def step(self, action):
        if self.legs:
            self.rule.update(self)
            for leg, flag in zip(self.legs, self.rule.flag):
                leg.ground_contact = flag
        return super().step(action)


def check_flag_rule(policies, seeds):
    """How well LegFlagRule reproduces Gymnasium's flag in Box2D: step by step beside the real
    flag, and as the flag the heuristic flies with."""
    for name, policy in policies.items():
        env = make_env("lab")
        lander = env.unwrapped
        same_flag = steps = 0
        touching_vs_distance = {(t, d): 0 for t in (False, True) for d in (False, True)}
        for seed in seeds:
            obs, _ = env.reset(seed=seed)
            rule = LegFlagRule()
            while True:
                rule.update(lander)
                distances = [core_distances(lander, leg) for leg in lander.legs]
                obs, _, terminated, truncated, _ = env.step(policy(lander, obs))
                for k, leg in enumerate(lander.legs):
                    steps += 1
                    same_flag += rule.flag[k] == leg.ground_contact
                    touched = touched_edges(lander, leg)
                    for i, d in enumerate(distances[k]):
                        if d < 0.3:
                            touching_vs_distance[(i in touched, d < TOUCH_DISTANCE)] += 1
                if terminated or truncated:
                    break
        env.close()
        near = sum(touching_vs_distance.values())
        agree = touching_vs_distance[(True, True)] + touching_vs_distance[(False, False)]
        print(f"{name}: the rule's flag equals Gymnasium's on {same_flag / steps:.2%} of {steps} leg-steps;")
        print(f"  Box2D's `touching` equals 'core distance < {TOUCH_DISTANCE}' on {agree / near:.2%} of {near} leg-edge pairs within 0.3")
    flown = gym_episodes(policies["heuristic"], seeds, rng="lab")
    env = gym.wrappers.TimeLimit(RuleFlagLander(), max_episode_steps=1000)
    ruled = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        length = 0
        while True:
            obs, _, terminated, truncated, _ = env.step(heuristic(env.unwrapped, obs))
            length += 1
            if terminated or truncated:
                ruled.append(length)
                break
    d, dse = mean_se([r - f.length for r, f in zip(ruled, flown)])
    m, mse = mean_se(ruled)
    g, gse = mean_se([f.length for f in flown])
    print(f"heuristic flown with the rule's flag: mean length {m:.1f} ± {mse:.1f} (Gymnasium's flag {g:.1f} ± {gse:.1f}), seed by seed {d:+.1f} ± {dse:.1f}")


# ---------------------------------------------------------------------------------------------
# Lunar Lab, through its CLI


LINE = re.compile(r"^\s*\d+\s+\S+\s+seed\s+(\d+)\s+return\s+(-?[\d.]+)\s+(\d+) steps .*\s(Landed|Crashed|OutOfBounds|TimeLimit)\s*$")


MAX_HEADER = 1 << 26


def read_safetensors(path, names):
    """The named tensors of a safetensors file as numpy arrays (the format: an 8-byte header
    length, a JSON header, the raw little-endian data)."""
    dtypes = {"F32": "<f4", "I64": "<i8", "U64": "<u8", "U8": "u1"}
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    if n > MAX_HEADER or 8 + n > len(data):
        sys.exit(f"{path}: not a safetensors file")
    header = json.loads(data[8 : 8 + n])
    out = {}
    for name in names:
        entry = header[name]
        start, end = entry["data_offsets"]
        out[name] = np.frombuffer(data[8 + n + start : 8 + n + end], dtype=dtypes[entry["dtype"]]).reshape(entry["shape"])
    return out


def lunar_episodes(lunar, expert, seeds):
    """One flight per seed in Lunar Lab's env: `lunar demos record` flies the expert once per seed,
    `lunar demos info` prints each flight's return, steps and outcome, and the recorded
    observations give the step of the first leg contact."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "flights.safetensors")
        subprocess.run(
            [lunar, "demos", "record", "--expert", expert, "--episodes", str(len(seeds)),
             "--first-seed", str(seeds[0]), "--out", path],
            check=True, stdout=subprocess.DEVNULL,
        )
        info = subprocess.run([lunar, "demos", "info", "--demos", path], check=True, capture_output=True, text=True).stdout
        steps = read_safetensors(path, ["obs", "final_obs", "episode_start", "episode_length", "episode_seed"])
    first_contact = {}
    for i, seed in enumerate(steps["episode_seed"]):
        start, n = int(steps["episode_start"][i]), int(steps["episode_length"][i])
        # The state after action t is obs[t + 1], or final_obs after the last one.
        after = np.vstack([steps["obs"][start + 1 : start + n], steps["final_obs"][i : i + 1]])
        touched = np.flatnonzero((after[:, 6] > 0) | (after[:, 7] > 0))
        first_contact[int(seed)] = int(touched[0]) + 1 if len(touched) else None
    by_seed = {}
    for line in info.splitlines():
        m = LINE.match(line)
        if m:
            seed = int(m.group(1))
            by_seed[seed] = Flight(float(m.group(2)), int(m.group(3)), m.group(4), first_contact.get(seed))
    missing = [s for s in seeds if s not in by_seed]
    if missing:
        sys.exit(f"`lunar demos info` printed no flight for seeds {missing[:5]}...")
    return [by_seed[s] for s in seeds]


# ---------------------------------------------------------------------------------------------


def mean_se(values):
    x = np.asarray(values, dtype=float)
    if len(x) < 2:
        return (float(x.mean()) if len(x) else float("nan"), float("nan"))
    return (float(x.mean()), float(x.std(ddof=1) / math.sqrt(len(x))))


def summary(episodes):
    n = len(episodes)
    landed = [e for e in episodes if e.outcome == "Landed"]
    settle = [e.length - e.first_contact for e in landed if e.first_contact is not None]
    lost = [e.flag_lost for e in episodes if e.flag_lost is not None]
    return {
        "n": n,
        "return": mean_se([e.ret for e in episodes]),
        "length": mean_se([e.length for e in episodes]),
        "landed_length": mean_se([e.length for e in landed])[0],
        "outcomes": {o: sum(e.outcome == o for e in episodes) / n for o in OUTCOMES},
        "first_contact_landed": mean_se([e.first_contact for e in landed if e.first_contact is not None])[0],
        "contact_to_end_landed": mean_se(settle)[0],
        "contact_to_end_landed_median": float(np.median(settle)) if settle else float("nan"),
        "contact_to_end_landed_p90": float(np.percentile(settle, 90)) if settle else float("nan"),
        "flights_flag_false_while_touching": sum(k > 0 for k in lost) if lost else None,
        "flag_cleared_while_touching": (
            {kind: sum(e.clears[kind] for e in episodes) for kind in ("two edges", "next edge")}
            if all(e.clears is not None for e in episodes) else None
        ),
        "lengths": [e.length for e in episodes],
    }


def paired_length_difference(a, b):
    """Mean ± standard error of a's length minus b's, seed by seed (same seeds in both)."""
    return mean_se([x - y for x, y in zip(a["lengths"], b["lengths"])])


COLUMNS = ("Gymnasium", "Lunar Lab", "Box2D, Lab seeds", "B2D, counted flag")


def report(name, gym_s, same_s, counted_s, lab_s):
    """Prints the four columns; true when Lunar Lab meets the bars against Gymnasium's seeds."""
    ok = True
    print(f"\n{name}  ({gym_s['n']} episodes each)")
    print(f"  {'':26} {COLUMNS[0]:>16} {COLUMNS[1]:>16} {'ratio':>6}  {'bar':8} {COLUMNS[2]:>16} {'ratio':>6} {COLUMNS[3]:>17} {'ratio':>6}")
    for key, bar in (("return", RETURN_BAR), ("length", LENGTH_BAR)):
        (g, gse), (o, ose), (b, bse), (c, cse) = gym_s[key], lab_s[key], same_s[key], counted_s[key]
        ratio = o / g
        passed = abs(ratio - 1.0) <= bar
        ok &= passed
        verdict = f"±{bar:.0%} {'ok' if passed else 'FAIL'}"
        print(f"  mean {key:21} {g:7.1f} ± {gse:5.1f}  {o:7.1f} ± {ose:5.1f} {ratio:6.3f}  {verdict:8} {b:7.1f} ± {bse:5.1f} {o / b:6.3f} {c:8.1f} ± {cse:5.1f} {o / c:6.3f}")
    rows = (
        ("mean length, landed", "landed_length", "16.1f"),
        ("first contact, landed", "first_contact_landed", "16.1f"),
        ("contact→end, landed: mean", "contact_to_end_landed", "16.1f"),
        ("  median", "contact_to_end_landed_median", "16.0f"),
        ("  90th percentile", "contact_to_end_landed_p90", "16.0f"),
    )
    for label, key, fmt in rows:
        g, o, b, c = (format(x[key], fmt) for x in (gym_s, lab_s, same_s, counted_s))
        print(f"  {label:26} {g} {o} {'':16} {b} {'':6} {c:>17}")
    for o in OUTCOMES:
        print(f"  {o:26} {gym_s['outcomes'][o]:15.0%} {lab_s['outcomes'][o]:16.0%} {'':16} {same_s['outcomes'][o]:15.0%} {'':6} {counted_s['outcomes'][o]:16.0%}")
    lost = [x["flights_flag_false_while_touching"] for x in (gym_s, same_s, counted_s)]
    print(f"  {'flag false while touching':26} {lost[0]:16} {'':16} {'':16} {lost[1]:16} {'':6} {lost[2]:17}   (flights)")
    for kind in ("two edges", "next edge"):
        n = [x["flag_cleared_while_touching"][kind] for x in (gym_s, same_s, counted_s)]
        print(f"  {'  cleared, ' + kind:26} {n[0]:16} {'':16} {'':16} {n[1]:16} {'':6} {n[2]:17}   (times)")
    for label, other in (("Box2D, Lab seeds", same_s), ("Box2D, counted flag", counted_s)):
        d, dse = paired_length_difference(lab_s, other)
        print(f"  length, Lunar Lab − {label}, seed by seed: {d:+.1f} ± {dse:.1f}")
    return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--lunar", default=os.path.join(ROOT, "target", "release", "lunar"))
    ap.add_argument("--json", help="also write the figures to this file")
    ap.add_argument("--check-flag-rule", action="store_true",
                    help="only check, in Box2D, the rule Lunar Lab's env computes the legs' flags by")
    args = ap.parse_args()
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))

    ppo = load_sb3_ppo(PPO_ZIP)
    if args.check_flag_rule:
        check_flag_rule({"heuristic": lambda env, s: heuristic(env, s), "SB3 PPO": lambda env, s: ppo(s)}, seeds)
        return 0
    runs = {
        "heuristic (discrete)": (lambda env, s: heuristic(env, s), "heuristic"),
        "SB3 PPO ppo_trained.zip (greedy)": (lambda env, s: ppo(s), PPO_ZIP),
    }
    ok = True
    figures = {}
    for name, (gym_policy, expert) in runs.items():
        gym_s = summary(gym_episodes(gym_policy, seeds))
        same_s = summary(gym_episodes(gym_policy, seeds, rng="lab"))
        counted_s = summary(gym_episodes(gym_policy, seeds, rng="lab", counted_leg_flag=True))
        lab_s = summary(lunar_episodes(args.lunar, expert, seeds))
        ok &= report(name, gym_s, same_s, counted_s, lab_s)
        figures[name] = {"gymnasium": gym_s, "box2d_lab_seeds": same_s, "box2d_lab_seeds_counted_leg_flag": counted_s, "lunar_lab": lab_s}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=1)
    print("\nratio: Lunar Lab / Gymnasium; later ratios: Lunar Lab / Box2D on the same (Lab) seeds, with Gymnasium's")
    print("leg flag and with a leg flag that counts touching edges (as Lunar Lab's); contact→end: steps from the")
    print("first leg contact to the end of landed flights")
    print("all bars met" if ok else "some bars NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
