"""Stable-Baselines3 fixtures for Lunar Lab's SB3 import and export (tests/fixtures/sb3/).

Run through tools/sb3/run.sh, which makes the pinned venv (requirements.txt beside this file).
The Rust tests never run Python: they read the committed zips and the JSON written here.

    run.sh small           untrained PPO, continuous PPO, DQN, A2C, PPO with net_arch
                           dict(pi=[32], vf=[128, 128]) and ReLU (small budgets), and their outputs
    run.sh trained         PPO with rl-zoo's LunarLander settings for 1M steps, its outputs and its
                           greedy mean over 100 Gymnasium episodes
    run.sh check-export    `lunar export` of the pretrained PPO and DQN, loaded by SB3's PPO.load /
                           DQN.load, predictions compared with `lunar forward` on the 64 observations

For every model, `<name>.json` holds SB3's raw network outputs on the 64 observations of
observations.json: action logits (discrete PPO/A2C), action means and log_std (continuous),
Q-values (DQN), state values, and the greedy actions of `model.predict(deterministic=True)`.
"""
import json
import os
import subprocess
import sys
import tempfile
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import A2C, DQN, PPO
from stable_baselines3.common.env_util import make_vec_env

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
OUT = os.path.join(ROOT, "tests", "fixtures", "sb3")
ENV_ID = "LunarLander-v3"
N_OBS = 64

# Two cores shared with the rest of the machine: one thread keeps the run predictable.
torch.set_num_threads(1)


def observations():
    """64 observations from random-action episodes of Gymnasium's LunarLander (every 7th step),
    so they cover flight, contact and the edges of the state space the way real inputs do."""
    path = os.path.join(OUT, "observations.json")
    if os.path.exists(path):
        with open(path) as f:
            return np.array(json.load(f)["observations"], dtype=np.float32)
    env = gym.make(ENV_ID)
    rng = np.random.default_rng(16)
    obs_list, episode = [], 0
    obs, _ = env.reset(seed=episode)
    step = 0
    while len(obs_list) < N_OBS:
        if step % 7 == 0:
            obs_list.append(obs.astype(np.float32))
        obs, _, terminated, truncated, _ = env.step(int(rng.integers(4)))
        step += 1
        if terminated or truncated:
            episode += 1
            obs, _ = env.reset(seed=episode)
    data = np.stack(obs_list)
    with open(path, "w") as f:
        json.dump({"source": f"{ENV_ID}, random actions, every 7th step, episodes seeded 0..", "observations": data.tolist()}, f)
    return data


def outputs(model, obs):
    """SB3's raw outputs, computed through the policy's own modules (not the distribution object,
    which would normalise the logits)."""
    policy = model.policy
    x = torch.as_tensor(obs)
    out = {}
    with torch.no_grad():
        if isinstance(model, DQN):
            out["q_values"] = policy.q_net(x).numpy().tolist()
        else:
            features = policy.extract_features(x)
            if policy.share_features_extractor:
                latent_pi, latent_vf = policy.mlp_extractor(features)
            else:
                latent_pi = policy.mlp_extractor.forward_actor(features[0])
                latent_vf = policy.mlp_extractor.forward_critic(features[1])
            head = policy.action_net(latent_pi).numpy().tolist()
            if isinstance(model.action_space, gym.spaces.Discrete):
                out["logits"] = head
            else:
                out["means"] = head
                out["log_std"] = policy.log_std.numpy().tolist()
            out["values"] = policy.value_net(latent_vf).squeeze(-1).numpy().tolist()
    actions, _ = model.predict(obs, deterministic=True)
    out["actions"] = actions.tolist()
    return out


def save(name, model, obs, extra=None):
    model.save(os.path.join(OUT, f"{name}.zip"))
    record = {"file": f"{name}.zip", "algorithm": type(model).__name__, **outputs(model, obs)}
    record.update(extra or {})
    with open(os.path.join(OUT, f"{name}.json"), "w") as f:
        json.dump(record, f)
    print(f"saved {name}", flush=True)


def gymnasium_mean(model, env_kwargs=None, episodes=100):
    env = gym.make(ENV_ID, **(env_kwargs or {}))
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=10_000 + i)
        done, ret = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            ret += float(reward)
            done = terminated or truncated
        returns.append(ret)
    return {"episodes": episodes, "seeds": "10000..10099", "mean": float(np.mean(returns)), "std": float(np.std(returns))}


def small(obs):
    save("ppo_untrained", PPO("MlpPolicy", ENV_ID, seed=0), obs)

    model = PPO("MlpPolicy", make_vec_env(ENV_ID, n_envs=4, seed=1, env_kwargs={"continuous": True}), n_steps=512, seed=1)
    model.learn(20_000)
    save("ppo_continuous", model, obs)

    model = DQN("MlpPolicy", ENV_ID, learning_starts=1000, seed=2)
    model.learn(10_000)
    save("dqn", model, obs)

    model = A2C("MlpPolicy", make_vec_env(ENV_ID, n_envs=4, seed=3), seed=3)
    model.learn(10_000)
    save("a2c", model, obs)

    kwargs = {"net_arch": {"pi": [32], "vf": [128, 128]}, "activation_fn": torch.nn.ReLU}
    model = PPO("MlpPolicy", make_vec_env(ENV_ID, n_envs=4, seed=4), n_steps=512, policy_kwargs=kwargs, seed=4)
    model.learn(10_000)
    save("ppo_arch", model, obs)


def trained(obs):
    # rl-zoo's LunarLander PPO hyperparameters.
    env = make_vec_env(ENV_ID, n_envs=16, seed=0)
    model = PPO("MlpPolicy", env, n_steps=1024, batch_size=64, gae_lambda=0.98, gamma=0.999, n_epochs=4, ent_coef=0.01, seed=0)
    started = time.time()
    model.learn(1_000_000)
    minutes = (time.time() - started) / 60
    score = gymnasium_mean(model)
    print(f"trained PPO: {minutes:.1f} min, Gymnasium greedy mean {score['mean']:.1f} +- {score['std']:.1f}", flush=True)
    save("ppo_trained", model, obs, {"gymnasium": score, "train_steps": 1_000_000})


def check_export(obs):
    """Our export, loaded by SB3, predicts what our own forward pass computes."""
    lunar = os.environ.get("LUNAR", os.path.join(ROOT, "target", "debug", "lunar"))
    obs_path = os.path.join(OUT, "observations.json")
    report = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, cls, key in [("ppo", PPO, "logits"), ("ppo_continuous", PPO, "means"), ("dqn", DQN, "q_values")]:
            weights = os.path.join(ROOT, "pretrained", f"{name}.safetensors")
            zip_path = os.path.join(tmp, f"{name}.zip")
            subprocess.run([lunar, "export", "--weights", weights, "--sb3", zip_path], check=True)
            ours = json.loads(subprocess.run([lunar, "forward", "--weights", weights, "--obs", obs_path], check=True, capture_output=True, text=True).stdout)
            model = cls.load(zip_path, device="cpu")
            theirs = outputs(model, obs)
            a, b = np.array(ours[key]), np.array(theirs[key])
            diff = float(np.max(np.abs(a - b)))
            # Q-values and values reach the hundreds, where 1e-5 is below an f32's spacing.
            rel = float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))
            acts = np.abs(np.array(theirs["actions"], dtype=np.float64) - np.array(ours["actions"], dtype=np.float64))
            same_actions = bool(np.all(acts <= 1e-5))
            report[name] = {"max_abs_diff": diff, "max_rel_diff": rel, "same_greedy_actions": same_actions}
            print(f"export {name}: SB3 {cls.__name__}.load ok; on the 64 observations max |SB3 - ours| on {key} = {diff:.2e} "
                  f"(relative to max(1, |SB3|): {rel:.2e}), greedy actions equal: {same_actions}", flush=True)
    # predict() must agree; the raw outputs differ by float summation order (printed above).
    ok = all(r["same_greedy_actions"] for r in report.values())
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    os.makedirs(OUT, exist_ok=True)
    mode = sys.argv[1] if len(sys.argv) > 1 else "small"
    obs = observations()
    {"small": small, "trained": trained, "check-export": check_export}[mode](obs)
