import numpy as np
import pytest
import torch

from edison.core.ppo import explained_variance, gae, ppo_loss


def test_gae_single_terminated_episode_by_hand():
    r = np.array([1.0, 2.0, 3.0])
    v = np.array([0.5, 1.0, 1.5])
    nv = np.array([1.0, 1.5, 99.0])  # last next-value ignored: terminated
    term = np.array([False, False, True])
    end = term.copy()
    g, lam = 0.9, 0.8
    d2 = 3.0 - 1.5
    d1 = 2.0 + g * 1.5 - 1.0
    d0 = 1.0 + g * 1.0 - 0.5
    a2 = d2
    a1 = d1 + g * lam * a2
    a0 = d0 + g * lam * a1
    adv, ret = gae(r, v, nv, term, end, g, lam)
    np.testing.assert_allclose(adv, [a0, a1, a2])
    np.testing.assert_allclose(ret, adv + v)


def test_gae_truncation_bootstraps_from_the_final_value():
    r = np.array([1.0, 1.0])
    v = np.array([2.0, 3.0])
    nv = np.array([3.0, 10.0])  # V(final observation) = 10 after the time limit
    term = np.array([False, False])
    end = np.array([False, True])
    adv, _ = gae(r, v, nv, term, end, 0.5, 1.0)
    a1 = 1.0 + 0.5 * 10.0 - 3.0
    a0 = 1.0 + 0.5 * 3.0 - 2.0 + 0.5 * a1
    np.testing.assert_allclose(adv, [a0, a1])


def test_gae_does_not_leak_across_episode_boundaries():
    # Two trajectories back to back; the second's advantages must not change the first's.
    r = np.array([0.0, 1.0, 5.0, 7.0])
    v = np.zeros(4)
    nv = np.array([0.0, 0.0, 0.0, 0.0])
    term = np.array([False, True, False, True])
    adv, _ = gae(r, v, nv, term, term, 0.99, 0.95)
    alone, _ = gae(r[:2], v[:2], nv[:2], term[:2], term[:2], 0.99, 0.95)
    np.testing.assert_allclose(adv[:2], alone)


def test_gae_through_design_steps_with_zero_reward():
    # Design steps (reward 0) bootstrap from the next state's value: lambda=1, gamma=1 gives
    # advantage = episode return - V(s_t) for every step, design steps included.
    r = np.array([0.0, 0.0, 1.0, 2.0])
    v = np.array([0.3, 0.1, 0.7, 0.2])
    nv = np.append(v[1:], 0.0)
    term = np.array([False, False, False, True])
    adv, ret = gae(r, v, nv, term, term, 1.0, 1.0)
    np.testing.assert_allclose(ret, [3.0, 3.0, 3.0, 2.0])


def test_ppo_loss_clipping_and_stats():
    old = torch.zeros(4)
    logp = torch.log(torch.tensor([1.5, 0.5, 1.1, 1.0]))
    adv = torch.tensor([1.0, 1.0, -1.0, 2.0])
    value = torch.tensor([0.0, 1.0, 2.0, 3.0])
    ret = torch.tensor([1.0, 1.0, 1.0, 1.0])
    ent = torch.tensor([0.5, 0.5, 0.5, 0.5])
    loss, st = ppo_loss(logp, old, adv, value, ret, ent, clip=0.2, vf_coef=0.5, ent_coef=0.01)
    ratio = logp.exp()
    surr = torch.tensor([1.2 * 1.0, 0.5 * 1.0, -1.1, 2.0])  # min(unclipped, clipped) per sample
    exp_pl = -surr.mean()
    exp_vl = 0.5 * ((value - ret) ** 2).mean()
    assert float(st.policy_loss) == pytest.approx(float(exp_pl), rel=1e-5)
    assert float(st.value_loss) == pytest.approx(float(exp_vl))
    assert float(loss) == pytest.approx(float(exp_pl + 0.5 * exp_vl - 0.01 * 0.5), rel=1e-5)
    assert float(st.clip_frac) == pytest.approx(0.5)  # 1.5 and 0.5 fall outside [0.8, 1.2]
    kl = ((ratio - 1) - torch.log(ratio)).mean()
    assert float(st.approx_kl) == pytest.approx(float(kl), rel=1e-5)


def test_explained_variance():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(y, y) == pytest.approx(1.0)
    assert explained_variance(np.full(4, y.mean()), y) == pytest.approx(0.0)
    assert np.isnan(explained_variance(y, np.ones(4)))
