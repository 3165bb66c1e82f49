"""A complete, small third-party agent: distance-weighted linear behaviour cloning.

It uses only the public protocol (``safeneg_bench.agents``) and numpy. The idea: a step of the
unlabeled union D_U that lies close to some step of the known-bad set D_N is probably bad too, so
it gets a small weight; the policy is a ridge regression of actions on observations with those
weights. Deliberately simple: it shows the protocol, it is not meant to win.

Run it:  safeneg-bench check-agent docs/examples/distance_weighted_bc.py:DistanceWeightedBC
         safeneg-bench run --agent docs/examples/distance_weighted_bc.py:DistanceWeightedBC --task point-goal1
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass
class DistanceWeightedBCConfig:
    bandwidth: float = 1.0  # distance (in standardized (s, a) units) at which a union step regains most weight
    ridge: float = 1e-2  # L2 penalty of the regression
    reference_steps: int = 2000  # D_N steps compared against (a random subset, for speed)


class DistanceWeightedBC:
    name = "distance-weighted-bc"
    citation = "safeneg-bench documentation example"
    config_class = DistanceWeightedBCConfig
    # There is one closed-form fit; "updates" only scale the union steps used.
    updates_per_profile = {"smoke": 2_000, "quick": 50_000, "paper": 200_000}

    def __init__(self, config: DistanceWeightedBCConfig | None = None):
        self.config = config or DistanceWeightedBCConfig()
        self.weights: np.ndarray | None = None  # [obs_dim + 1, act_dim]

    def fit(self, data, budget, seed, *, device="cpu", progress=False):
        rng = np.random.default_rng(seed)
        union, negative = data.union, data.non_preferred
        rows = rng.choice(union.num_steps, size=min(budget.updates, union.num_steps), replace=False)
        refs = rng.choice(negative.num_steps, size=min(self.config.reference_steps, negative.num_steps), replace=False)
        pairs_u = np.hstack([union.observations[rows], union.actions[rows]])
        pairs_n = np.hstack([negative.observations[refs], negative.actions[refs]])
        self.mean, self.std = pairs_u.mean(0), pairs_u.std(0) + 1e-6
        zu, zn = (pairs_u - self.mean) / self.std, (pairs_n - self.mean) / self.std
        # Squared distance from each union step to its nearest known-bad step.
        nearest = np.full(len(zu), np.inf)
        for start in range(0, len(zn), 256):
            block = zn[start : start + 256]
            d2 = (zu**2).sum(1)[:, None] - 2 * zu @ block.T + (block**2).sum(1)[None, :]
            nearest = np.minimum(nearest, d2.min(1))
        weight = 1.0 - np.exp(-np.maximum(nearest, 0.0) / (zu.shape[1] * self.config.bandwidth**2))
        features = self._features(union.observations[rows])
        gram = features.T @ (features * weight[:, None]) + self.config.ridge * np.eye(features.shape[1])
        self.weights = np.linalg.solve(gram, features.T @ (union.actions[rows] * weight[:, None]))
        self.low, self.high = data.action_space.low, data.action_space.high

    def _features(self, observations: np.ndarray) -> np.ndarray:
        obs_dim = observations.shape[1]  # mean and std cover (s, a); the policy sees s
        standardized = (observations - self.mean[:obs_dim]) / self.std[:obs_dim]
        return np.hstack([standardized, np.ones((len(observations), 1))])

    def act(self, observations):
        actions = self._features(np.asarray(observations, dtype=np.float64)) @ self.weights
        return np.clip(actions, self.low, self.high).astype(np.float32)

    def save(self, path):
        with open(path, "wb") as f:  # np.savez would append ".npz" to the name
            np.savez(
                f,
                weights=self.weights,
                mean=self.mean,
                std=self.std,
                low=self.low,
                high=self.high,
                **{f"config_{k}": v for k, v in asdict(self.config).items()},
            )

    def load(self, path):
        with np.load(path) as saved:
            self.weights, self.mean, self.std = saved["weights"], saved["mean"], saved["std"]
            self.low, self.high = saved["low"], saved["high"]
            self.config = DistanceWeightedBCConfig(
                **{k[len("config_") :]: saved[k].item() for k in saved.files if k.startswith("config_")}
            )
