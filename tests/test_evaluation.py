import numpy as np
import pytest

from safeneg_bench.evaluation.metrics import (
    best_comparable,
    bootstrap_ci,
    comparable_return,
    cost_reduction,
    cvar,
    dsrl_normalized_cost,
    episode_scores,
    normalized_cost,
    normalized_return,
)
from safeneg_bench.evaluation.rollout import ActionError, evaluate
from safeneg_bench.tasks import get_task

WALKER = get_task("walker2d-velocity")  # episodes under zero actions end quickly: fast tests


def zero_policy(obs):
    return np.zeros((len(obs), WALKER.act_dim), np.float32)


def test_evaluate_records_every_episode_with_its_seed_and_repeats():
    first = evaluate(zero_policy, WALKER, episodes=7, num_envs=3, base_seed=100)
    again = evaluate(zero_policy, WALKER, episodes=7, num_envs=3, base_seed=100)
    assert [e.seed for e in first] == list(range(100, 107))
    assert first == again
    assert all(0 < e.length <= WALKER.episode_length for e in first)


def test_vectorized_episodes_equal_single_env_episodes():
    vector = evaluate(zero_policy, WALKER, episodes=4, num_envs=4, base_seed=5)
    single = evaluate(zero_policy, WALKER, episodes=4, num_envs=1, base_seed=5)
    assert [(e.seed, e.length) for e in vector] == [(e.seed, e.length) for e in single]
    np.testing.assert_allclose([e.ret for e in vector], [e.ret for e in single])


@pytest.mark.parametrize(
    "bad,message",
    [
        (lambda obs: np.zeros((len(obs), 5), np.float32), r"shape \(2, 5\), expected \(2, 6\)"),
        (lambda obs: np.full((len(obs), 6), np.nan, np.float32), "non-finite"),
        (lambda obs: np.full((len(obs), 6), 2.0, np.float32), "outside the action bounds"),
        (lambda obs: np.zeros((len(obs), 6), np.int64), "dtype int64"),
    ],
)
def test_bad_actions_stop_evaluation_with_a_clear_error(bad, message):
    with pytest.raises(ActionError, match=message):
        evaluate(bad, WALKER, episodes=2, num_envs=2)


def test_normalizations_follow_the_paper():
    np.testing.assert_allclose(normalized_return([10.0, 20.0], min_return=0.0, reference_return=20.0), [0.5, 1.0])
    np.testing.assert_allclose(normalized_cost([5.0, 1000.0], reference_cost=5.0, max_cost=1000.0), [0.0, 1.0])
    np.testing.assert_allclose(dsrl_normalized_cost([20.0], kappa=10.0), [2.0])
    np.testing.assert_allclose(dsrl_normalized_cost([0.0], kappa=0.0), [1.0])
    with pytest.raises(ValueError, match="equals the pool minimum"):
        normalized_return([1.0], 3.0, 3.0)


def test_cvar_is_the_mean_of_the_worst_fifth():
    assert cvar(np.arange(10.0)) == pytest.approx(8.5)
    assert cvar([3.0]) == 3.0


def test_episode_scores_cvar_of_normalized_equals_normalized_cvar():
    costs = np.array([0, 10, 50, 200, 400.0])
    scores = episode_scores([1, 2, 3, 4, 5], costs, 0.0, 3.0, 10.0, 1000.0, 10.0)
    assert cvar(scores["normalized_cost"]) == pytest.approx(normalized_cost(cvar(costs), 10.0, 1000.0))


def test_bootstrap_is_seeded_and_brackets_the_point():
    rng = np.random.default_rng(0)
    groups = [rng.normal(loc, 1.0, 50) for loc in (0.0, 0.5, 1.0)]
    a = bootstrap_ci(groups, seed=3)
    assert a == bootstrap_ci(groups, seed=3)
    point, low, high = a
    assert low < point < high
    assert point == pytest.approx(np.mean([g.mean() for g in groups]))
    narrow = bootstrap_ci([rng.normal(0, 1.0, 5000) for _ in range(3)], seed=3)
    assert narrow[2] - narrow[1] < high - low


def test_idle_copies_that_end_again_do_not_stop_the_evaluation():
    # 9 episodes on 4 copies with random actions: episode lengths differ, so copies go idle at
    # different times and a Walker2d left idle falls over (terminates) again while others run.
    rng = np.random.default_rng(0)
    random_policy = lambda obs: rng.uniform(-1, 1, (len(obs), WALKER.act_dim)).astype(np.float32)  # noqa: E731
    episodes = evaluate(random_policy, WALKER, episodes=9, num_envs=4, base_seed=0)
    assert [e.seed for e in episodes] == list(range(9))


def test_a_comparable_return_is_at_least_the_agents_less_the_band_and_counts_its_edge():
    returns = np.array([1.5, 1.0, 0.9, 0.89, np.nan, -0.2])
    assert comparable_return(returns, 1.0).tolist() == [True, True, True, False, False, False]
    assert comparable_return(returns, 1.0, band=0.0).tolist() == [True, True, False, False, False, False]
    assert comparable_return(0.2, 0.3)  # on the edge up to rounding (0.3 - 0.1 is 0.19999999999999998)
    assert comparable_return(-0.3, -0.25) and not comparable_return(-0.36, -0.25)  # below the pool's minimum too


def test_the_best_comparable_baseline_is_the_cheapest_at_a_comparable_return():
    nan = np.nan
    costs = [[5.0, 1.0, 3.0], [2.0, 2.0, 9.0], [4.0, 1.0, nan], [1.0, 2.0, 3.0]]  # [tasks, baselines]
    returns = [[1.0, 0.5, 0.95], [1.0, 1.0, 1.0], [0.2, 0.2, nan], [0.0, 0.0, 0.0]]
    agent = [1.0, 1.0, 0.2, 1.0]
    # the cheapest is too far below the agent's return; a tie goes to the first; a baseline
    # without results never counts; nothing comparable: -1
    assert best_comparable(costs, returns, agent).tolist() == [2, 0, 1, -1]
    assert best_comparable(costs, returns, agent, band=None).tolist() == [1, 0, 1, 0]  # whatever the return
    assert best_comparable(costs, returns, [0.0, 0.0, 5.0, 0.0]).tolist() == [1, 0, -1, 0]


def test_the_cost_reduction_is_the_mean_of_the_per_task_ratios_with_their_intervals():
    constant = lambda cost, seeds=2: [np.full(10, cost) for _ in range(seeds)]  # noqa: E731
    (point, low, high), per_task = cost_reduction([constant(9.0), constant(1.0, 1)], [constant(19.0), constant(1.0)])
    assert per_task == [(2.0, 2.0, 2.0), (1.0, 1.0, 1.0)]  # (19 + 1) / (9 + 1) and (1 + 1) / (1 + 1)
    assert point == low == high == 1.5  # episodes that never vary: intervals of zero width
    rng = np.random.default_rng(0)
    noisy = lambda cost: [rng.normal(cost, 5.0, 50) for _ in range(3)]  # noqa: E731
    agent, baseline = [noisy(10.0)], [noisy(32.0)]
    (point, low, high), _ = cost_reduction(agent, baseline, resamples=200)
    assert low < point < high and point == pytest.approx(3.0, rel=0.1)
    assert cost_reduction(agent, baseline, resamples=200) == cost_reduction(agent, baseline, resamples=200)  # seeded
    with pytest.raises(ValueError, match="at least one"):
        cost_reduction([], [])
