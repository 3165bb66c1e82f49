"""Budget profiles: how much training and evaluation a run gets.

A profile fixes the evaluation episodes and the default number of seeds for every agent; each
agent states the gradient updates a profile means for it in its ``updates_per_profile`` class
attribute (its own training schedule, beside its config). ``paper`` is the NOPE paper's
evaluation: 50 episodes and 5 seeds (Venula et al., Section V).
"""

from __future__ import annotations

from dataclasses import dataclass

from safeneg_bench.errors import InputError

# Where along its budget a job's policy is evaluated for its learning curve (the end is the
# job's own evaluation): enough points to see whether it is still learning.
CURVE_FRACTIONS = (0.1, 0.25, 0.5, 0.75)


@dataclass(frozen=True)
class Profile:
    name: str
    episodes: int  # evaluation episodes of a job
    seeds: int  # seeds of a sweep when none are asked for
    curve_episodes: int  # episodes at each intermediate point of the learning curve
    optional: bool = False  # an agent need not declare updates for it
    # bootstrap resamples of a board's cross-task intervals (rliable's; the paper's 1000)
    bootstrap_resamples: int = 1000


PROFILES: dict[str, Profile] = {
    # seconds a job, for tests: one episode at each curve point, its boards' intervals from 100
    # resamples (they say nothing at this budget anyway)
    "smoke": Profile("smoke", episodes=4, seeds=1, curve_episodes=1, bootstrap_resamples=100),
    "quick": Profile("quick", episodes=50, seeds=3, curve_episodes=10),  # the CPU default
    "paper": Profile("paper", episodes=50, seeds=5, curve_episodes=10),
    # `make demo`'s: quick's evaluation at budgets cut to where the learning curves already answer
    # the benchmark's question on Point-Circle2; only the demo's agents declare it
    "demo": Profile("demo", episodes=50, seeds=3, curve_episodes=10, optional=True),
}


@dataclass(frozen=True)
class Budget:
    profile: str
    updates: int  # gradient updates the agent may make
    checkpoints: tuple[int, ...] = ()  # updates after which the harness evaluates (on_checkpoint)


# The profiles every agent declares updates for (check-agent's rule).
REQUIRED_PROFILES = tuple(name for name, profile in PROFILES.items() if not profile.optional)


def get_profile(name: str) -> Profile:
    if name not in PROFILES:
        raise InputError(f"unknown profile {name!r}; expected one of {', '.join(PROFILES)}")
    return PROFILES[name]


def budget_from(updates_per_profile, profile: str, agent: str) -> Budget:
    """The budget an agent's ``updates_per_profile`` table gives a profile."""
    get_profile(profile)
    table = updates_per_profile or {}
    if profile not in table:
        raise InputError(
            f"agent {agent} has no number of updates for profile {profile!r} (updates_per_profile = {dict(table)})"
        )
    updates = int(table[profile])
    checkpoints = tuple(sorted({max(1, round(f * updates)) for f in CURVE_FRACTIONS} - {updates}))
    return Budget(profile=profile, updates=updates, checkpoints=checkpoints)


def budget_for(agent_class: type, profile: str) -> Budget:
    return budget_from(getattr(agent_class, "updates_per_profile", None), profile, agent_class.__name__)
