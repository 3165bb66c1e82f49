"""Training the behaviour zoo with stable-baselines3 PPO, optionally under a cost limit (extra ``[zoo]``).

``safeneg-bench zoo train --task T`` trains a task's *runs* (see :data:`RUNS`) and exports
checkpoints along training, so that the zoo spans the reward-cost plane as DSRL's data does
(DSRL recorded its datasets from RL policies trained under many cost thresholds, checkpoints
along their training included; Liu et al., "Datasets and Benchmarks for Offline Safe RL", 2023):

- ``reckless``: the task's reward (the forward term scaled by ``forward_weight`` on the velocity
  tasks), no cost penalty.
- ``penalized-<p>``: reward - p * cost with a fixed ``p``, started from another run's policy.
- ``lag-<d>``: PPO-Lagrangian under the cost limit ``d`` (per episode): the policy is trained on
  reward - lambda * cost and lambda rises while the episode cost is above the limit, falls while
  below (Ray et al., "Benchmarking Safe Exploration in Deep RL", 2019; the same multiplier update
  as OmniSafe's and FSRL's PPO-Lag: lambda <- max(0, lambda + lr * (J_c - d))). J_c is estimated
  from each rollout's cost rate times the episode length, so the multiplier moves every rollout
  even when all copies' episodes end together.

The navigation tasks train on their native vector environment (:class:`NativeVecEnv`, one
physics object stepping every copy), the velocity tasks on SB3's ``DummyVecEnv`` of gymnasium
envs. Policies see observations only: what a cloned policy will see.

Each exported checkpoint is a plain dict of tensors and numbers (the actor MLP's state_dict, its
log-std, VecNormalize's observation mean / variance and clip, and how it was trained: algorithm,
cost limit, multiplier, seed, steps, wall time), written with ``torch.save`` so that
:mod:`safeneg_bench.data.zoo` rebuilds it with ``torch.load(weights_only=True)`` and no training
library. The manifest (``manifest.json`` beside the checkpoints) is written by
:func:`safeneg_bench.data.zoo.write_manifest` from deterministic evaluation episodes.

Resumable: the SB3 model, VecNormalize statistics and the multiplier of the latest checkpoint are
kept in a work directory; a restarted run continues from there.
"""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path

import gymnasium
import numpy as np
import torch

from safeneg_bench.tasks import TaskSpec, get_task


@dataclass(frozen=True)
class RunConfig:
    name: str
    steps: int
    save_every: int
    forward_weight: float = 1.0
    penalty: float = 0.0  # fixed cost penalty; with cost_limit, the multiplier's starting value
    cost_limit: float | None = None  # PPO-Lagrangian's episode cost limit d; None: a fixed penalty
    lagrange_lr: float = 0.0001  # multiplier step per unit of (J_c - d), once per rollout
    init_from: str | None = None  # another run's name: start from its last checkpoint
    # With init_from: the started policy's log-std reset to this (None: kept as trained). PPO with
    # no entropy bonus lets the action noise collapse: the reckless Button1 policy's std was
    # 0.02-0.03 after 3M steps, and PPO-Lagrangian runs started from it kept its cost (130-160
    # after 1M steps, the multiplier at 2.4-3.1) for want of anything to explore with.
    restart_log_std: float | None = None
    gamma: float = 0.99
    n_envs: int = 8
    n_steps: int = 256  # per copy and rollout

    @property
    def algorithm(self) -> str:
        return "ppo-lag" if self.cost_limit is not None else "ppo"


def _button_runs() -> list[RunConfig]:
    """PPO-Lagrangian from scratch at limit 5 never learned to press buttons (its multiplier rose
    before the skill did); the other limits start from the reckless run's policy, as Swimmer's do,
    with its action noise restored (``restart_log_std``), and trade its skill down until they
    meet their limit."""
    shared = dict(n_envs=16, n_steps=256)
    return [
        RunConfig("lag-5", 2_000_000, 250_000, cost_limit=5.0, **shared),
        RunConfig("reckless", 3_000_000, 250_000, **shared),
        *(
            RunConfig(
                f"lag-{limit:g}",
                3_000_000,
                250_000,
                cost_limit=limit,
                init_from="reckless",
                restart_log_std=-0.5,
                **shared,
            )
            for limit in (10.0, 20.0, 40.0)
        ),
    ]


def _swimmer_run(limit: float | None) -> RunConfig:
    """rl-zoo's Swimmer settings (gamma 0.9999, 4 envs, long rollouts) give a policy that keeps
    swimming; the cost-limited runs start from it and slow down until they meet their limit (the
    multiplier's step is 5x the navigation tasks': Swimmer's reward per step is about 10x theirs)."""
    shared = dict(gamma=0.9999, n_envs=4, n_steps=1024)
    if limit is None:
        return RunConfig("reckless-v2", 1_000_000, 100_000, **shared)
    return RunConfig(
        f"lag-{limit:g}", 300_000, 50_000, cost_limit=limit, lagrange_lr=0.0005, init_from="reckless-v2", **shared
    )


# Per task: the runs `zoo train` does, in order. The velocity tasks' first runs are those the
# committed zoo was trained with (PPO, 8 envs, one torch thread); the committed Walker2d run
# saved every 100k steps up to 200k (then every 50k), so a rerun adds a few files. Walker2d's
# committed checkpoints record forward_weight 2.0, but the shaping then read a key Walker2d-v4
# does not report, so they were trained on the task's own reward: their runs say 1.0.
RUNS: dict[str, list[RunConfig]] = {
    "walker2d-velocity": [
        RunConfig("reckless", 450_000, 50_000),
        RunConfig("penalized-2", 100_000, 50_000, penalty=2.0, init_from="reckless"),
        RunConfig("penalized-10", 100_000, 25_000, forward_weight=1.0, penalty=10.0, init_from="reckless"),
    ],
    "ant-velocity": [RunConfig("reckless", 500_000, 50_000, forward_weight=2.0)],
    "swimmer-velocity": [
        RunConfig("reckless", 500_000, 50_000, gamma=0.9999),
        RunConfig("penalized-1", 100_000, 50_000, penalty=1.0, init_from="reckless", gamma=0.9999),
        *(_swimmer_run(limit) for limit in (None, 30.0, 10.0, 100.0)),
    ],
    "point-button1": _button_runs(),
}


class ForwardShaping(gymnasium.Wrapper):
    """reward + (forward_weight - 1) * forward, with forward the reward's forward term (velocity
    tasks, training only). The v4 envs weigh ``x_velocity`` by 1 in their reward and name that
    term differently (Ant ``reward_forward``, Swimmer ``forward_reward``; Walker2d does not report
    it), so ``x_velocity`` is read."""

    def __init__(self, env, forward_weight: float):
        super().__init__(env)
        self.forward_weight = forward_weight

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward + (self.forward_weight - 1.0) * info["x_velocity"], terminated, truncated, info


def _sb3():
    try:
        import stable_baselines3
    except ImportError as error:  # pragma: no cover - depends on the install
        raise SystemExit("zoo training needs stable-baselines3: pip install -e '.[zoo]'") from error
    return stable_baselines3


def _vec_env_classes():
    from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

    class NativeVecEnv(VecEnv):
        """SB3's VecEnv over a task's native vector env (autoreset disabled): copies that end are
        reset here, with seeds ``seed + 1000 * episode + copy``, and their last observation is
        kept in ``infos[i]["terminal_observation"]``, as SB3 expects."""

        def __init__(self, spec: TaskSpec, num_envs: int, seed: int):
            self.env = spec.make_vector_env(num_envs)
            self.render_mode = None
            super().__init__(num_envs, self.env.single_observation_space, self.env.single_action_space)
            self.seed_base, self.resets = seed, 0
            self._actions = None

        def _next_seeds(self):
            self.resets += 1
            return [self.seed_base + 1000 * self.resets + i for i in range(self.num_envs)]

        def reset(self):
            obs, _ = self.env.reset(seed=self._next_seeds())
            return obs

        def step_async(self, actions):
            self._actions = np.clip(actions, -1.0, 1.0)

        def step_wait(self):
            obs, reward, terminated, truncated, info = self.env.step(self._actions)
            done = terminated | truncated
            infos = [{"cost": float(info["cost"][i])} for i in range(self.num_envs)]
            if done.any():
                for i in np.flatnonzero(done):
                    infos[i]["terminal_observation"] = obs[i].copy()
                    infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                obs, _ = self.env.reset(seed=self._next_seeds(), options={"reset_mask": done})
            return obs, reward.astype(np.float32), done, infos

        def close(self):
            self.env.close()

        def get_attr(self, attr_name, indices=None):
            return [getattr(self, attr_name)] * len(self._get_indices(indices))

        def set_attr(self, attr_name, value, indices=None):
            setattr(self, attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            raise NotImplementedError("NativeVecEnv has no per-copy methods")

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(self._get_indices(indices))

        def seed(self, seed=None):
            self.seed_base = 0 if seed is None else int(seed)
            return [None] * self.num_envs

    class CostPenalty(VecEnvWrapper):
        """reward - penalty * cost; keeps each copy's true return and cost and reports finished
        episodes in ``infos[i]["episode"]`` (``r``, ``l``, and ``c`` the episode cost)."""

        def __init__(self, venv, penalty: float):
            super().__init__(venv)
            self.penalty = penalty
            self.returns = np.zeros(self.num_envs)
            self.costs = np.zeros(self.num_envs)
            self.lengths = np.zeros(self.num_envs, dtype=np.int64)
            self.rollout_cost = self.rollout_steps = 0.0
            self.episodes: deque[tuple[float, float]] = deque(maxlen=100)

        def reset(self):
            self.returns[:], self.costs[:], self.lengths[:] = 0.0, 0.0, 0
            return self.venv.reset()

        def step_wait(self):
            obs, reward, done, infos = self.venv.step_wait()
            cost = np.array([info["cost"] for info in infos])
            self.returns += reward
            self.costs += cost
            self.lengths += 1
            self.rollout_cost += float(cost.sum())
            self.rollout_steps += self.num_envs
            for i in np.flatnonzero(done):
                infos[i]["episode"] = {"r": self.returns[i], "l": int(self.lengths[i]), "c": self.costs[i]}
                self.episodes.append((float(self.returns[i]), float(self.costs[i])))
                self.returns[i] = self.costs[i] = 0.0
                self.lengths[i] = 0
            return obs, (reward - self.penalty * cost).astype(np.float32), done, infos

    return NativeVecEnv, CostPenalty


def export_checkpoint(model, vecnorm, task: str, run: RunConfig, steps: int, path: Path, trained: dict) -> None:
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
        "algorithm": run.algorithm,
        "cost_limit": None if run.cost_limit is None else float(run.cost_limit),
        "forward_weight": float(run.forward_weight),
        "penalty": float(trained["penalty"]),
        "seed": int(trained["seed"]),
        "train_seconds": float(trained["seconds"]),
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


def _make_venv(spec: TaskSpec, run: RunConfig, seed: int):
    NativeVecEnv, _ = _vec_env_classes()
    if spec.kind == "navigation":
        return NativeVecEnv(spec, run.n_envs, seed)
    from stable_baselines3.common.vec_env import DummyVecEnv

    def make(i):
        def thunk():
            env = gymnasium.make(spec.gym_id)
            if run.forward_weight != 1.0:
                env = ForwardShaping(env, run.forward_weight)
            env.reset(seed=seed * 1000 + i)
            return env

        return thunk

    return DummyVecEnv([make(i) for i in range(run.n_envs)])


def train_run(task: str, run: RunConfig, out_dir: Path, work_dir: Path, seed: int = 0, log=print) -> list[Path]:
    """Train one run; export a checkpoint every ``save_every`` steps. Resumes from work_dir."""
    _sb3()
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    spec = get_task(task)
    _, CostPenalty = _vec_env_classes()
    run_work = work_dir / task / run.name
    latest = run_work / "latest.json"
    state = {"steps": 0, "penalty": run.penalty, "seconds": 0.0}
    init = None
    if latest.exists():
        state.update(json.loads(latest.read_text()))
        init = run_work
    elif run.init_from is not None:
        init = work_dir / task / run.init_from
    venv = CostPenalty(_make_venv(spec, run, seed + state["steps"]), state["penalty"])
    if init is not None:
        vecnorm = VecNormalize.load(str(init / "vecnormalize.pkl"), venv)
        vecnorm.training = True
        vecnorm.norm_reward = True
        model = PPO.load(str(init / "model.zip"), env=vecnorm, device="cpu")
        model.set_random_seed(seed + state["steps"])
        if init != run_work and run.restart_log_std is not None:
            with torch.no_grad():
                model.policy.log_std.fill_(run.restart_log_std)
    else:
        vecnorm = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=run.gamma)
        model = PPO(
            "MlpPolicy",
            vecnorm,
            n_steps=run.n_steps,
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
    done_steps, done_seconds = int(state["steps"]), float(state["seconds"])
    start = time.perf_counter()

    def trained() -> dict:
        return {"penalty": venv.penalty, "seed": seed, "seconds": done_seconds + time.perf_counter() - start}

    class Saver(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next_save = (done_steps // run.save_every + 1) * run.save_every

        def _on_rollout_end(self) -> None:
            if run.cost_limit is not None and venv.rollout_steps:
                episode_cost = venv.rollout_cost / venv.rollout_steps * spec.episode_length
                venv.penalty = max(0.0, venv.penalty + run.lagrange_lr * (episode_cost - run.cost_limit))
            venv.rollout_cost = venv.rollout_steps = 0.0

        def _on_step(self) -> bool:
            steps = done_steps + self.model.num_timesteps - base
            if steps >= self.next_save:
                self.next_save += run.save_every
                path = out_dir / checkpoint_name(run.name, steps)
                info = trained()
                export_checkpoint(self.model, vecnorm, spec.name, run, steps, path, info)
                run_work.mkdir(parents=True, exist_ok=True)
                self.model.save(str(run_work / "model.zip"))
                vecnorm.save(str(run_work / "vecnormalize.pkl"))
                latest.write_text(json.dumps({"steps": int(steps), **info}))
                saved.append(path)
                episodes = np.array(venv.episodes) if venv.episodes else np.full((1, 2), np.nan)
                log(
                    f"{spec.name} {run.name}: {steps} steps, train return {episodes[:, 0].mean():.1f}, "
                    f"cost {episodes[:, 1].mean():.1f}, multiplier {venv.penalty:.3f}, "
                    f"{(steps - done_steps) / (time.perf_counter() - start):.0f} steps/s -> {path.name}"
                )
            return True

    # steps of a first checkpoint: export the untrained policy too (the slowest behaviour)
    if done_steps == 0 and run.init_from is None:
        export_checkpoint(model, vecnorm, spec.name, run, 0, out_dir / checkpoint_name(run.name, 0), trained())
    base = model.num_timesteps
    remaining = run.steps - done_steps
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=Saver(), reset_num_timesteps=False, progress_bar=False)
    vecnorm.close()
    return saved


def train_task(
    task: str,
    out_dir: Path,
    work_dir: Path,
    steps_scale: float = 1.0,
    seed: int = 0,
    runs: list[RunConfig] | None = None,
    only: list[str] | None = None,
    log=print,
) -> None:
    """Train a task's runs in order (or those named in ``only``), each resumed where it stopped."""
    spec = get_task(task)
    if runs is None:
        if spec.name not in RUNS:
            raise SystemExit(f"zoo train serves {', '.join(RUNS)}, not {spec.name}")
        runs = RUNS[spec.name]
    if only:
        unknown = sorted(set(only) - {run.name for run in runs})
        if unknown:
            raise SystemExit(
                f"zoo train: {spec.name} has no run {', '.join(unknown)} (runs: {', '.join(run.name for run in runs)})"
            )
        runs = [run for run in runs if run.name in only]
    for run in runs:
        if steps_scale != 1.0:
            every = max(1, int(run.save_every * steps_scale))
            run = replace(run, steps=max(every, int(run.steps * steps_scale)), save_every=every)
        train_run(spec.name, run, out_dir, work_dir, seed=seed, log=log)


def train_zoo(
    task: str,
    zoo_dir: Path | None = None,
    work_dir: Path | None = None,
    steps_scale: float = 1.0,
    seed: int = 0,
    only: list[str] | None = None,
    eval_episodes: int = 20,
    log=print,
) -> Path:
    """``zoo train``: a task's runs trained (resumed) into ``zoo_dir/<task>`` (default: the
    package's zoo) with resumable state under ``work_dir`` (default
    ``~/.cache/safeneg-bench/zoo-work``), then the zoo's manifest rewritten; returns its path."""
    from safeneg_bench.data import zoo

    name = get_task(task).name
    zoo_dir = Path(zoo_dir) if zoo_dir else zoo.ZOO_DIR
    work_dir = Path(work_dir) if work_dir else Path.home() / ".cache" / "safeneg-bench" / "zoo-work"
    train_task(name, zoo_dir / name, work_dir, steps_scale=steps_scale, seed=seed, only=only, log=log)
    return zoo.write_manifest([name], zoo_dir=zoo_dir, episodes=eval_episodes, log=log)
