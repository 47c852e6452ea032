"""Hyperparameter search over many processes and machines: Optuna samples and prunes, and every
trial is one `lunar train` run.

Any number of these processes, on one machine or many, share one Optuna storage: a journal file
(`--storage study.log`, on a shared file system across machines) or an RDB URL
(`--storage postgresql://...`). Each process asks the storage for the next trial until the study
holds `--trials` of them, so together they run exactly that many.

The search space is Lunar Lab's own (`lunar tune --print-space`: the registry's default ranges,
changed by an optional `--space` file), nothing of it is copied here. A trial's configuration
is written as `trial-NNNN/config.json` and trained with
`lunar train --config ... --steps ... --eval-every ...`; every evaluation line it prints
("eval at N steps, ...: K episodes  mean M ...") is an intermediate value reported at step
k * eval_every for the k-th one, as `lunar tune` does, and the objective is the mean of the last
3 evaluations. A pruned trial's process is stopped.

    tools/tune/run.sh run --agent ppo --trials 40 --steps 300000 --eval-every 50000 --storage tune/ppo.log
    tools/tune/run.sh report --storage tune/ppo.log --trials 40      # the table and the checks
"""

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import time

import optuna
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend
from optuna.trial import TrialState

LAST_K = 3
EVAL_LINE = re.compile(r"^eval at (\d+) steps, .*?: (\d+) episodes\s+mean (\S+)")


def storage_of(spec):
    if "://" in spec:
        return spec
    return JournalStorage(JournalFileBackend(spec))


# The binary of the checkout this driver belongs to, wherever the driver is started from.
DEFAULT_LUNAR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "target", "release", "lunar")


class Refused(Exception):
    """A reason to stop before any trial runs, printed as one line instead of a traceback."""


def lunar_json(lunar, args):
    if not os.path.isfile(lunar):
        raise Refused(f"no lunar binary at {os.path.normpath(lunar)}: build it with `cargo build --release --bin lunar`, or give --lunar PATH")
    out = subprocess.run([lunar, *args], capture_output=True, text=True)
    if out.returncode != 0:
        # lunar's own message (a bad space file, an unknown agent) says what to change.
        raise Refused(out.stderr.strip() or f"`lunar {' '.join(args)}` exited with {out.returncode}")
    return json.loads(out.stdout)


def suggest(trial, dim):
    """One parameter of Lunar Lab's space as an Optuna distribution."""
    name, kind = dim["name"], dim["kind"]
    if kind == "float":
        return trial.suggest_float(name, dim["low"], dim["high"], log=dim["log"])
    if kind == "int":
        return trial.suggest_int(name, dim["low"], dim["high"], log=dim["log"])
    values = dim["values"]
    if all(v is None or isinstance(v, (bool, int, float, str)) for v in values):
        return trial.suggest_categorical(name, values)
    # Optuna's categoricals hold scalars: layer lists go through their JSON text.
    return json.loads(trial.suggest_categorical(name, [json.dumps(v) for v in values]))


def config_of(space, params, steps):
    """The trial's hyperparameters as `lunar train --config` reads them (dotted names nested,
    nested configs in full from the defaults)."""
    config = {}
    for name, value in list(space["fixed"].items()) + list(params.items()):
        keys = name.split(".")
        node = config
        for key in keys[:-1]:
            node = node.setdefault(key, dict(space["defaults"][key]))
        node[keys[-1]] = value
    keys = space["budget"].split(".")
    node = config
    for key in keys[:-1]:
        node = node.setdefault(key, dict(space["defaults"][key]))
    node[keys[-1]] = steps
    return config


def objective_of(curve):
    tail = [v for _, v in curve[-LAST_K:]]
    return sum(tail) / len(tail)


def run_trial(args, space, trial):
    params = {dim["name"]: suggest(trial, dim) for dim in space["space"]}
    trial_dir = os.path.join(args.out_dir, f"trial-{trial.number:04d}")
    # A trial number is handed out once by the storage: a directory already there means a
    # duplicate, which the report would show; refuse rather than overwrite.
    os.makedirs(trial_dir, exist_ok=False)
    config_path = os.path.join(trial_dir, "config.json")
    config = config_of(space, params, args.steps)
    with open(config_path, "w") as f:
        json.dump(config, f, indent=1)
    trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
    trial.set_user_attr("config", config)
    command = [
        args.lunar, "train", "--agent", args.agent, "--config", config_path, "--steps", str(args.steps),
        "--eval-every", str(args.eval_every), "--eval-episodes", str(args.eval_episodes),
        "--seed", str(trial.number), "--report-every", str(args.eval_every),
        "--out", os.path.join(trial_dir, "weights.safetensors"),
    ]
    curve = []
    with open(os.path.join(trial_dir, "train.log"), "w") as log:
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for line in process.stdout:
            log.write(line)
            match = EVAL_LINE.match(line)
            if not match:
                continue
            value = float(match.group(3))
            step = min((len(curve) + 1) * args.eval_every, args.steps)
            curve.append((step, value))
            trial.report(value, step)
            if trial.should_prune():
                process.kill()
                process.wait()
                print(f"trial {trial.number:>3} pruned at {step} steps ({value:.1f})  {params}", flush=True)
                raise optuna.TrialPruned()
        code = process.wait()
    if code != 0:
        raise RuntimeError(f"lunar train exited with {code}: see {trial_dir}/train.log")
    if not curve:
        raise RuntimeError(f"lunar train printed no evaluation: see {trial_dir}/train.log")
    value = objective_of(curve)
    print(f"trial {trial.number:>3} complete  value {value:.1f}  {params}", flush=True)
    return value


def run(args):
    space_args = ["tune", "--agent", args.agent, "--print-space"] + (["--space", args.space] if args.space else [])
    space = lunar_json(args.lunar, space_args)
    sampler = optuna.samplers.TPESampler(seed=args.seed) if args.sampler == "tpe" else optuna.samplers.RandomSampler(seed=args.seed)
    pruner = {
        "median": optuna.pruners.MedianPruner(),
        "asha": optuna.pruners.SuccessiveHalvingPruner(min_resource=args.eval_every, reduction_factor=3),
        "none": optuna.pruners.NopPruner(),
    }[args.pruner]
    study = optuna.create_study(
        study_name=args.study_name, storage=storage_of(args.storage), sampler=sampler, pruner=pruner,
        direction="maximize", load_if_exists=True,
    )
    os.makedirs(args.out_dir, exist_ok=True)
    while len(study.get_trials(deepcopy=False)) < args.trials:
        trial = study.ask()
        if trial.number >= args.trials:
            # Another process asked at the same moment for the last one: this trial is surplus,
            # marked failed without running so the study's count stays exact.
            study.tell(trial, state=TrialState.FAIL)
            break
        try:
            study.tell(trial, run_trial(args, space, trial))
        except optuna.TrialPruned:
            study.tell(trial, state=TrialState.PRUNED)
        except Exception as e:  # a failed trial must not stop the other processes' study
            print(f"trial {trial.number:>3} failed: {e}", file=sys.stderr, flush=True)
            study.tell(trial, state=TrialState.FAIL)
    finished = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]
    if finished:
        best = study.best_trial
        with open(os.path.join(args.out_dir, "best.json"), "w") as f:
            json.dump(best.user_attrs["config"], f, indent=1)
        print(f"best so far: trial {best.number} value {best.value:.1f} -> {args.out_dir}/best.json", flush=True)


def report(args):
    """The study's trials and the checks of a shared run: every number from 0 once, every trial
    finished, and each run by exactly one process."""
    try:
        study = optuna.load_study(study_name=args.study_name, storage=storage_of(args.storage))
    except KeyError:
        raise Refused(f"no study named `{args.study_name}` in {args.storage} (see --study-name)")
    trials = study.get_trials(deepcopy=False)
    for t in trials:
        value = f"{t.value:8.1f}" if t.value is not None else "       -"
        steps = max(t.intermediate_values) if t.intermediate_values else 0
        print(f"trial {t.number:>3}  {t.state.name:<8} {value}  evals {len(t.intermediate_values)} (to {steps} steps)  by {t.user_attrs.get('worker', '?')}")
    numbers = [t.number for t in trials]
    counted = [t for t in trials if t.number < args.trials]
    surplus = [t for t in trials if t.number >= args.trials]
    workers = sorted({t.user_attrs.get("worker", "?") for t in counted})
    duplicates = len(numbers) - len(set(numbers))
    lost = [n for n in range(args.trials) if n not in numbers]
    unfinished = [t.number for t in counted if t.state not in (TrialState.COMPLETE, TrialState.PRUNED)]
    dirs = sorted(d for d in os.listdir(args.out_dir) if d.startswith("trial-")) if os.path.isdir(args.out_dir) else []
    print(f"{len(counted)} trials by {len(workers)} processes ({', '.join(workers)}); "
          f"{sum(t.state == TrialState.COMPLETE for t in counted)} complete, {sum(t.state == TrialState.PRUNED for t in counted)} pruned; "
          f"{len(surplus)} surplus (asked in a race, never run); {len(dirs)} trial directories")
    print(f"duplicate numbers: {duplicates}; lost numbers: {lost}; unfinished: {unfinished}")
    ok = duplicates == 0 and not lost and not unfinished and len(dirs) == len(counted)
    print("check: " + ("no duplicate or lost trials" if ok else "FAILED"))
    return 0 if ok else 1


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("run", "report"):
        p = sub.add_parser(name)
        p.add_argument("--storage", required=True, help="a journal file path, or an RDB URL (sqlite:///s.db, postgresql://...)")
        p.add_argument("--study-name", default="lunar")
        p.add_argument("--trials", type=int, required=True, help="trials in the whole study, over all processes")
        p.add_argument("--out-dir", default="tune/optuna", help="one trial-NNNN directory per trial (shared by the processes)")
        if name == "run":
            p.add_argument("--agent", required=True)
            p.add_argument("--steps", type=int, required=True)
            p.add_argument("--eval-every", type=int, required=True)
            p.add_argument("--eval-episodes", type=int, default=10)
            p.add_argument("--space", help="a space file (docs/tuning.md)")
            p.add_argument("--sampler", choices=["tpe", "random"], default="tpe")
            p.add_argument("--pruner", choices=["median", "asha", "none"], default="median")
            p.add_argument("--seed", type=int, default=None, help="this process's sampler seed (give each process its own)")
            p.add_argument("--lunar", default=DEFAULT_LUNAR, help="the lunar binary (default: this checkout's release build)")
    args = parser.parse_args()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        if args.command == "run":
            started = time.time()
            run(args)
            print(f"process {os.getpid()} done in {time.time() - started:.0f}s", flush=True)
            return 0
        return report(args)
    except Refused as e:
        print(f"driver.py: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
