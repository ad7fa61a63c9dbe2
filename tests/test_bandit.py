import numpy as np
import pytest

from edison.core.bandit import BanditPopulation, majority, softmax, ucb_scores


def test_ucb_scores_match_the_formula():
    values = np.array([2.0, 1.0])
    counts = np.array([3, 1])
    recent = np.array([2.0, 2.0, 2.0, 1.0])
    c = np.array([0.5, 1.5])
    s = ucb_scores(values, counts, c, recent)
    mu, sd = recent.mean(), recent.std()
    z = (values - mu) / sd
    bonus = np.sqrt(np.log(1 + 4) / (1 + counts))
    np.testing.assert_allclose(s, z[None] + c[:, None] * bonus[None])


def test_unvisited_arm_has_zero_z_and_the_largest_bonus():
    s = ucb_scores(np.array([1.0, np.nan]), np.array([5, 0]), np.array([1.0]), np.array([1.0, 1.0, 2.0]))
    assert s[0, 1] > s[0, 0]
    assert np.isfinite(s).all()


def test_majority_vote_and_ties():
    rng = np.random.default_rng(0)
    assert majority(np.array([0, 1, 1, 1, 0, 1, 0]), rng) == 1
    ties = [majority(np.array([0, 1]), rng) for _ in range(400)]
    assert 150 < sum(ties) < 250


def test_constants_are_seeded_and_in_range():
    a = BanditPopulation(7, 50, np.random.default_rng(3))
    b = BanditPopulation(7, 50, np.random.default_rng(3))
    assert np.array_equal(a.c, b.c) and (a.c >= 0).all() and (a.c < 2).all() and len(a.c) == 7


def _play(pop, rng, means, pulls):
    arms = []
    for _ in range(pulls):
        arm = pop.select(rng)
        pop.update(arm, rng.normal(means[arm], 0.1))
        arms.append(arm)
    return np.array(arms)


def test_picks_the_better_arm_then_adapts_after_the_arms_swap():
    rng = np.random.default_rng(0)
    pop = BanditPopulation(7, 20, np.random.default_rng(1))
    arms = _play(pop, rng, means=(1.0, 0.0), pulls=400)
    assert (arms[-200:] == 0).mean() > 0.7
    assert pop.p > 0.6
    arms = _play(pop, rng, means=(0.0, 1.0), pulls=600)
    assert (arms[-200:] == 1).mean() > 0.7
    assert pop.p < 0.4


def test_p_is_mean_arm0_probability():
    pop = BanditPopulation(5, 10, np.random.default_rng(2))
    for arm, r in [(0, 1.0), (1, 0.0), (0, 2.0)]:
        pop.update(arm, r)
    assert pop.p == pytest.approx(softmax(pop.scores(), axis=1)[:, 0].mean())
    stats = pop.stats()
    assert stats["arm0_count"] == 2 and stats["arm1_value"] == 0.0 and stats["arm0_value"] == 1.5


def test_state_round_trip_continues_identically():
    pop = BanditPopulation(7, 5, np.random.default_rng(4))
    rng = np.random.default_rng(5)
    _play(pop, rng, (1.0, 0.5), 30)
    clone = BanditPopulation(7, 5, np.random.default_rng(99))
    clone.load_state_dict(pop.state_dict())
    r1, r2 = np.random.default_rng(6), np.random.default_rng(6)
    assert np.array_equal(_play(pop, r1, (0.0, 1.0), 50), _play(clone, r2, (0.0, 1.0), 50))


def test_bad_update_is_refused():
    with pytest.raises(ValueError):
        BanditPopulation(7, 5, np.random.default_rng(0)).update(2, 1.0)
