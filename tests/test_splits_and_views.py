import gc

import numpy as np
import pytest

from safeneg_bench.data import AgentData, SplitConfig, SplitError, Trajectories, make_split
from safeneg_bench.data.views import for_reference


def test_split_sizes_disjointness_and_mix(tiny_pool):
    config = SplitConfig(n_neg=5, n_union=10, union_neg_fraction=0.3)
    split = make_split(tiny_pool, config, seed=1)
    assert len(split.non_preferred) == 5 and len(split.union) == 10
    assert not set(split.non_preferred) & set(split.union)
    assert not tiny_pool.preferred[split.non_preferred].any()
    assert tiny_pool.preferred[split.union].sum() == 7  # 30% of 10 non-preferred
    assert set(split.preferred) == {i for i in split.union if tiny_pool.preferred[i]}


def test_same_seed_same_split_other_seed_other_split(tiny_pool):
    config = SplitConfig(n_neg=4, n_union=8, union_neg_fraction=0.5)
    a, b, c = (make_split(tiny_pool, config, seed=s) for s in (3, 3, 4))
    np.testing.assert_array_equal(a.union, b.union)
    np.testing.assert_array_equal(a.non_preferred, b.non_preferred)
    assert not (np.array_equal(a.union, c.union) and np.array_equal(a.non_preferred, c.non_preferred))


def test_impossible_split_says_what_the_pool_has(tiny_pool):
    n_pref = int(tiny_pool.preferred.sum())
    with pytest.raises(SplitError, match=f"has {30 - n_pref} non-preferred and {n_pref} preferred"):
        make_split(tiny_pool, SplitConfig(n_neg=50, n_union=500), seed=0)
    with pytest.raises(SplitError, match="union_neg_fraction must be in"):
        SplitConfig(union_neg_fraction=0.0)


def _reachable(root):
    """Every object reachable from root through references (the agent's whole view)."""
    seen, stack = {}, [root]
    while stack:
        obj = stack.pop()
        if id(obj) in seen or isinstance(obj, type):
            continue
        seen[id(obj)] = obj
        stack.extend(gc.get_referents(obj))
    return list(seen.values())


def test_agents_cannot_reach_rewards_costs_or_labels(tiny_pool, tiny_split, tiny_data):
    assert set(AgentData.__dataclass_fields__) == {
        "task",
        "observation_space",
        "action_space",
        "non_preferred",
        "union",
    }
    assert set(Trajectories.__dataclass_fields__) == {
        "observations",
        "actions",
        "next_observations",
        "terminals",
        "timeouts",
        "starts",
        "lengths",
    }
    forbidden = {
        id(tiny_pool),
        id(tiny_pool.rewards),
        id(tiny_pool.costs),
        id(tiny_pool.preferred),
        id(tiny_pool.returns),
        id(tiny_pool.episode_costs),
        id(tiny_split),
    }
    reachable = _reachable(tiny_data)
    assert not forbidden & {id(o) for o in reachable}
    arrays = [o for o in reachable if isinstance(o, np.ndarray)]
    assert all(a.base is None or a.base.base is None for a in arrays)  # own their memory
    union_rows = tiny_pool.step_indices(tiny_split.union)
    rewards = tiny_pool.rewards[union_rows]
    assert not any(a.shape == rewards.shape and np.array_equal(a, rewards) for a in arrays)
    assert not tiny_data.union.observations.flags.writeable


def test_view_holds_the_split_trajectories(tiny_pool, tiny_split, tiny_data):
    assert tiny_data.union.num_trajectories == 8 and tiny_data.non_preferred.num_trajectories == 4
    rows = tiny_pool.step_indices(tiny_split.union)
    np.testing.assert_array_equal(tiny_data.union.observations, tiny_pool.observations[rows])
    np.testing.assert_array_equal(tiny_data.union.lengths, tiny_pool.lengths[tiny_split.union])
    reference = for_reference(tiny_pool, tiny_split)
    assert reference.union.num_trajectories == len(tiny_split.preferred)


def test_segments_stay_inside_trajectories_and_mask_the_tail(tiny_data, rng):
    union = tiny_data.union
    segments = union.sample_segments(rng, 256, horizon=10)
    assert segments.observations.shape == (256, 10, union.observations.shape[1])
    assert segments.mask.shape == (256, 10) and segments.mask[:, 0].all()
    # A masked step repeats the last valid step; a valid step follows its predecessor in time.
    for b in range(256):
        valid = int(segments.mask[b].sum())
        assert segments.mask[b, :valid].all() and not segments.mask[b, valid:].any()
        np.testing.assert_array_equal(segments.observations[b, 1:valid], segments.next_observations[b, : valid - 1])
    short = Trajectories(
        *(np.zeros((3, 2), np.float32) for _ in range(3)),
        np.zeros(3, np.float32),
        np.array([0, 0, 1], np.float32),
        np.array([0]),
        np.array([3]),
    )
    seg = short.sample_segments(np.random.default_rng(0), 50, horizon=5)
    assert seg.mask.sum(axis=1).max() == 3
