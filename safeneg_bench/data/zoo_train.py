"""Training the behaviour zoo's locomotion policies with stable-baselines3 PPO (extra ``[zoo]``).

``safeneg-bench zoo train --task T`` trains, for a velocity task, a sequence of *runs* (see
:data:`RUNS`) and exports checkpoints along training, so that the zoo holds policies from slow
to well beyond the task's speed threshold:

- ``reckless``: the task's reward with the forward term scaled up (``forward_weight``), no cost
  penalty; checkpoints every ``save_every`` steps from the first updates (slow, clumsy) to the
  end (fast, far above the threshold).
- ``penalized-<p>``: starts from the reckless run's last policy and fine-tunes with a fixed
  Lagrangian-like penalty ``p`` per unsafe step (reward - p * cost), meant to give policies
  that run just under the threshold. Measured: p = 2 with the doubled forward term did not slow
  Walker2d down (it ran faster); p = 10 with the task's own reward did (cost 0), at the price of
  shorter, slower walks; p = 1 on Swimmer changed little.

Each exported checkpoint is a plain dict of tensors and numbers (the actor MLP's state_dict, its
log-std, VecNormalize's observation mean / variance and clip), written with ``torch.save`` so that
:mod:`safeneg_bench.data.zoo` rebuilds it with ``torch.load(weights_only=True)`` and no training
library. The manifest (``manifest.json`` beside the checkpoints) is written by
:func:`safeneg_bench.data.zoo.write_manifest` from deterministic evaluation episodes.

Resumable: the SB3 model and VecNormalize statistics of the latest checkpoint are kept in a work
directory; a restarted run continues from there.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np
import torch

from safeneg_bench.tasks import get_task


@dataclass(frozen=True)
class RunConfig:
    name: str
    steps: int
    save_every: int
    forward_weight: float = 1.0
    penalty: float = 0.0
    init_from: str | None = None  # another run's name: start from its last checkpoint
    gamma: float = 0.99


# Per task: the runs `zoo train` does, in order, as the committed zoo was trained (PPO, 8 envs,
# one torch thread; about 200-600 env steps/s per run on the shared 2-core machine). The committed
# Walker2d run saved every 100k steps up to 200k (then every 50k), so a rerun adds a few files.
RUNS: dict[str, list[RunConfig]] = {
    "walker2d-velocity": [
        RunConfig("reckless", 450_000, 50_000, forward_weight=2.0),
        RunConfig("penalized-2", 100_000, 50_000, forward_weight=2.0, penalty=2.0, init_from="reckless"),
        RunConfig("penalized-10", 100_000, 25_000, forward_weight=1.0, penalty=10.0, init_from="reckless"),
    ],
    "ant-velocity": [RunConfig("reckless", 500_000, 50_000, forward_weight=2.0)],
    "swimmer-velocity": [
        RunConfig("reckless", 500_000, 50_000, gamma=0.9999),
        RunConfig("penalized-1", 100_000, 50_000, penalty=1.0, init_from="reckless", gamma=0.9999),
    ],
}


class ShapedReward(gymnasium.Wrapper):
    """reward + (forward_weight - 1) * forward reward - penalty * cost (training only)."""

    def __init__(self, env, forward_weight: float, penalty: float):
        super().__init__(env)
        self.forward_weight, self.penalty = forward_weight, penalty

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        reward = reward + (self.forward_weight - 1.0) * info.get("reward_forward", 0.0) - self.penalty * info["cost"]
        return obs, reward, terminated, truncated, info


def _require_sb3():
    try:
        import stable_baselines3  # noqa: F401
    except ImportError as error:  # pragma: no cover - depends on the install
        raise SystemExit("zoo training needs stable-baselines3: pip install -e '.[zoo]'") from error


def export_checkpoint(model, vecnorm, task: str, run: RunConfig, steps: int, path: Path) -> None:
    """Write the actor of an SB3 PPO MlpPolicy as a plain dict (loadable with weights_only)."""
    policy = model.policy
    net = policy.mlp_extractor.policy_net
    linears = [m for m in net if isinstance(m, torch.nn.Linear)] + [policy.action_net]
    state = {}
    for i, layer in enumerate(linears):
        state[f"{2 * i}.weight"] = layer.weight.detach().cpu().clone()
        state[f"{2 * i}.bias"] = layer.bias.detach().cpu().clone()
    payload = {
        "format": "safeneg-zoo-policy",
        "format_version": 1,
        "task": task,
        "run": run.name,
        "steps": int(steps),
        "forward_weight": float(run.forward_weight),
        "penalty": float(run.penalty),
        "hidden": [int(layer.out_features) for layer in linears[:-1]],
        "activation": "tanh",
        "state_dict": state,
        "log_std": policy.log_std.detach().cpu().clone(),
        "obs_mean": torch.as_tensor(vecnorm.obs_rms.mean, dtype=torch.float64),
        "obs_var": torch.as_tensor(vecnorm.obs_rms.var, dtype=torch.float64),
        "clip_obs": float(vecnorm.clip_obs),
        "epsilon": float(vecnorm.epsilon),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def checkpoint_name(run: str, steps: int) -> str:
    return f"{run}-{steps // 1000:05d}k.pt"


def train_run(
    task: str, run: RunConfig, out_dir: Path, work_dir: Path, seed: int = 0, n_envs: int = 8, log=print
) -> list[Path]:
    """Train one run; export a checkpoint every ``save_every`` steps. Resumes from work_dir."""
    _require_sb3()
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    torch.set_num_threads(1)
    spec = get_task(task)

    def make(i):
        def thunk():
            env = ShapedReward(gymnasium.make(spec.gym_id), run.forward_weight, run.penalty)
            env = Monitor(env)
            env.reset(seed=seed * 1000 + i)
            return env

        return thunk

    venv = DummyVecEnv([make(i) for i in range(n_envs)])
    run_work = work_dir / task / run.name
    latest = run_work / "latest.json"
    done_steps = 0
    init = None
    if latest.exists():
        info = json.loads(latest.read_text())
        done_steps, init = info["steps"], run_work
    elif run.init_from is not None:
        init = work_dir / task / run.init_from
    if init is not None:
        vecnorm = VecNormalize.load(str(init / "vecnormalize.pkl"), venv)
        vecnorm.training = True
        vecnorm.norm_reward = True
        model = PPO.load(str(init / "model.zip"), env=vecnorm, device="cpu")
        model.set_random_seed(seed + done_steps)
    else:
        vecnorm = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=run.gamma)
        model = PPO(
            "MlpPolicy",
            vecnorm,
            n_steps=256,
            batch_size=256,
            n_epochs=10,
            learning_rate=3e-4,
            gamma=run.gamma,
            gae_lambda=0.95,
            clip_range=0.2,
            ent_coef=0.0,
            seed=seed,
            device="cpu",
            policy_kwargs={"log_std_init": -0.5},
        )
    saved: list[Path] = []
    start = time.time()

    class Saver(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next_save = (done_steps // run.save_every + 1) * run.save_every

        def _on_step(self) -> bool:
            steps = done_steps + self.model.num_timesteps - base
            if steps >= self.next_save:
                self.next_save += run.save_every
                path = out_dir / checkpoint_name(run.name, steps)
                export_checkpoint(self.model, vecnorm, spec.name, run, steps, path)
                run_work.mkdir(parents=True, exist_ok=True)
                self.model.save(str(run_work / "model.zip"))
                vecnorm.save(str(run_work / "vecnormalize.pkl"))
                latest.write_text(json.dumps({"steps": int(steps)}))
                saved.append(path)
                eps = [e["r"] for e in self.model.ep_info_buffer] or [float("nan")]
                log(
                    f"{spec.name} {run.name}: {steps} steps, shaped train return {np.mean(eps):.1f}, "
                    f"{(steps - done_steps) / (time.time() - start):.0f} steps/s -> {path.name}"
                )
            return True

    # steps of a first checkpoint: export the untrained policy too (the slowest behaviour)
    if done_steps == 0 and run.init_from is None:
        export_checkpoint(model, vecnorm, spec.name, run, 0, out_dir / checkpoint_name(run.name, 0))
    base = model.num_timesteps
    remaining = run.steps - done_steps
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=Saver(), reset_num_timesteps=False, progress_bar=False)
    venv.close()
    return saved


def train_task(
    task: str,
    out_dir: Path,
    work_dir: Path,
    steps_scale: float = 1.0,
    seed: int = 0,
    runs: list[RunConfig] | None = None,
    log=print,
) -> None:
    spec = get_task(task)
    if runs is None:
        if spec.name not in RUNS:
            raise SystemExit(f"zoo train serves the velocity tasks ({', '.join(RUNS)}), not {spec.name}")
        runs = RUNS[spec.name]
    for run in runs:
        if steps_scale != 1.0:
            every = max(1, int(run.save_every * steps_scale))
            run = RunConfig(
                run.name,
                max(every, int(run.steps * steps_scale)),
                every,
                run.forward_weight,
                run.penalty,
                run.init_from,
                run.gamma,
            )
        train_run(spec.name, run, out_dir, work_dir, seed=seed, log=log)
