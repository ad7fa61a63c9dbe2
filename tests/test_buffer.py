import numpy as np
import pytest

from edison.core.buffer import DesignBuffer, sampling_probs


def make(cap=3, temp=1.0, ema=0.5):
    return DesignBuffer(cap, temp, ema, key_fn=lambda d: d["k"])


def test_add_refresh_replace_reject():
    b = make(cap=3)
    assert b.insert({"k": "a"}, 1.0) == "added"
    assert b.insert({"k": "b"}, 5.0) == "added"
    assert b.insert({"k": "a"}, 3.0) == "refreshed"  # EMA: 0.5 * 1 + 0.5 * 3
    assert b.values().tolist() == [2.0, 5.0]
    assert b.insert({"k": "c"}, 0.0) == "added"
    assert len(b) == 3
    assert b.insert({"k": "d"}, -1.0) == "rejected"  # not better than the minimum (0.0)
    assert {"k": "d"} not in b
    assert b.insert({"k": "e"}, 4.0) == "replaced"  # replaces c (0.0), the minimum
    assert {"k": "c"} not in b and {"k": "e"} in b
    assert sorted(b.values().tolist()) == [2.0, 4.0, 5.0]
    assert [e.key for e in b.top(2)] == ["b", "e"]


def test_capacity_and_unique_keys_invariant_under_random_inserts():
    rng = np.random.default_rng(0)
    b = make(cap=10)
    for _ in range(2000):
        b.insert({"k": int(rng.integers(40))}, float(rng.normal()))
        keys = [e.key for e in b.entries]
        assert len(b) <= 10 and len(set(keys)) == len(keys)
        assert all(b._index[e.key] == i for i, e in enumerate(b.entries))


def test_full_buffer_keeps_the_best_distinct_designs():
    b = make(cap=5, ema=1.0)
    for k in range(20):
        b.insert({"k": k}, float(k))
    assert sorted(e.key for e in b.entries) == [15, 16, 17, 18, 19]


def test_sampling_probs_standardised_softmax():
    v = np.array([1000.0, 1001.0, 1002.0])
    p = sampling_probs(v, 1.0)
    z = (v - v.mean()) / v.std()
    expect = np.exp(z) / np.exp(z).sum()
    np.testing.assert_allclose(p, expect)
    np.testing.assert_allclose(sampling_probs(v * 10, 1.0), expect)  # scale free
    np.testing.assert_allclose(sampling_probs(np.array([3.0, 3.0]), 1.0), [0.5, 0.5])
    hot = sampling_probs(v, 0.1)
    assert hot[2] > 0.99  # a low temperature approaches argmax


def test_sampling_frequencies_follow_probs():
    b = make(cap=3)
    for k, v in zip("abc", [0.0, 1.0, 2.0]):
        b.insert({"k": k}, v)
    rng = np.random.default_rng(1)
    draws = [b.sample(rng)["k"] for _ in range(20000)]
    freq = np.array([draws.count(k) for k in "abc"]) / len(draws)
    np.testing.assert_allclose(freq, b.probs(), atol=0.015)


def test_state_round_trip():
    b = make(cap=4)
    for k, v in zip("abcd", [1.0, 2.0, 3.0, 4.0]):
        b.insert({"k": k}, v)
    b.insert({"k": "a"}, 9.0)
    state = b.state_dict(to_json=lambda d: d)
    c = make(cap=4)
    c.load_state_dict(state, from_json=lambda d: d)
    assert [(e.key, e.value, e.count) for e in c.entries] == [(e.key, e.value, e.count) for e in b.entries]
    assert c.insert({"k": "a"}, 0.0) == "refreshed"


@pytest.mark.parametrize("kw", [dict(capacity=0), dict(temperature=0.0), dict(ema=0.0), dict(ema=1.5)])
def test_bad_settings_are_refused(kw):
    args = dict(capacity=3, temperature=1.0, ema=0.5, key_fn=str)
    args.update(kw)
    with pytest.raises(ValueError):
        DesignBuffer(**args)


def test_rescore_replaces_values_ranks_by_latest_scores_and_drops_older_ones():
    b = make(cap=5, ema=0.5)
    for k, v in zip("abcde", [5.0, 4.0, 3.0, 2.0, 1.0]):
        b.insert({"k": k}, v)
    assert [e.key for e in b.top(3, by="score")] == ["a", "b", "c"]  # no scores yet: by value
    b.rescore(["a", "b", "c"], [0.5, 9.0, 2.5])
    assert [e.key for e in b.top(5, by="score")] == ["b", "c", "a", "d", "e"]  # scored first, by score
    assert b.values().tolist() == [0.5, 9.0, 2.5, 2.0, 1.0]  # values replaced
    assert [e.key for e in b.top(2)] == ["b", "c"]
    b.insert({"k": "b"}, 1.0)  # a later return is folded into the value, the score stays
    assert b.entries[1].value == 5.0 and b.entries[1].score == 9.0
    b.rescore(["d"], [3.0])  # a new round: the older scores are from an older policy
    assert [e.score for e in b.entries] == [None, None, None, 3.0, None]
    assert b.top(1, by="score")[0].key == "d"
    with pytest.raises(ValueError):
        b.top(1, by="age")


def test_effective_size_counts_the_designs_sampling_spreads_over():
    b = make(cap=4, temp=1.0)
    for k in "abcd":
        b.insert({"k": k}, 1.0)
    assert b.effective_size() == pytest.approx(4.0)
    b.rescore(["a"], [100.0])
    hot = make(cap=4, temp=0.01)
    hot.load_state_dict(b.state_dict(to_json=lambda d: d), from_json=lambda d: d)
    assert hot.effective_size() == pytest.approx(1.0, abs=1e-6)
    assert 1.0 < b.effective_size() < 4.0


def test_scores_survive_the_state_round_trip():
    b = make(cap=3)
    for k, v in zip("abc", [1.0, 2.0, 3.0]):
        b.insert({"k": k}, v)
    b.rescore(["a", "c"], [7.0, 0.5])
    c = make(cap=3)
    c.load_state_dict(b.state_dict(to_json=lambda d: d), from_json=lambda d: d)
    assert [(e.key, e.value, e.score) for e in c.entries] == [("a", 7.0, 7.0), ("b", 2.0, None), ("c", 0.5, 0.5)]
    old = b.state_dict(to_json=lambda d: d)
    for item in old["entries"]:
        del item["score"]  # written before re-evaluation existed
    c.load_state_dict(old, from_json=lambda d: d)
    assert [e.score for e in c.entries] == [None, None, None]
