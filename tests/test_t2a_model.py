"""The graph policy and PPO against Transform2Act (github Khrylx/Transform2Act, commit 23c5f0a).

Every expected number here is taken from Transform2Act's files (named with their line in a
comment), never from edison's own output.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from edison.models.gnn import GraphPolicy, SlotMLP

NODE_DIMS = {"skeleton": 9, "attribute": 9, "control": 18}


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# -- 4. initialisation of the joint-specialised layers -------------------------------------------------
# design_opt/models/jsmlp.py:12  W = zeros(max_index, out_dim, input_dim)
# design_opt/models/jsmlp.py:28  init.kaiming_uniform_(self.W, a=math.sqrt(5))
# design_opt/models/jsmlp.py:29-31  bias ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)), fan_in of W
# design_opt/models/jsmlp.py:50-52  rescale_linear: output W *= 0.1, b *= 0 (hopper.yml: rescale_linear true)
# design_opt/cfg/hopper.yml:13-14  index MLP hdims [128, 128]; gnn hdims [64, 64, 64] (line 11)
T2A_KAIMING_A = math.sqrt(5)
T2A_OUT_SCALE = 0.1
T2A_HDIMS = (128, 128)
T2A_GNN_DIM = 64


def t2a_index_linear_bound(d_in: int, d_out: int) -> float:
    """torch's kaiming_uniform_ bound, gain·√(3 / fan_in) with gain = √(2 / (1 + a²)), for a
    ``[max_index, out, in]`` tensor, whose fan_in is ``out · in`` (torch counts dim 1 as the input
    feature maps and dims 2: as the receptive field)."""
    fan_in = d_out * d_in
    gain = math.sqrt(2.0 / (1.0 + T2A_KAIMING_A ** 2))
    return gain * math.sqrt(3.0 / fan_in)


@pytest.mark.parametrize("out_dim", [3, 5, 1])  # skeleton logits, attribute means, control mean
def test_joint_specialised_init_matches_index_linear(out_dim):
    num_slots = 40
    mlp = SlotMLP(T2A_GNN_DIM, T2A_HDIMS, out_dim, num_slots)
    sizes = [T2A_GNN_DIM, *T2A_HDIMS, out_dim]
    assert len(mlp.weights) == 3
    for i, (w, b) in enumerate(zip(mlp.weights, mlp.biases)):
        d_in, d_out = sizes[i], sizes[i + 1]
        assert w.shape == (num_slots, d_in, d_out) and b.shape == (num_slots, d_out)
        bound = t2a_index_linear_bound(d_in, d_out)
        bias_bound = 1.0 / math.sqrt(d_out * d_in)
        last = i == len(sizes) - 2
        if last:
            bound *= T2A_OUT_SCALE
        w64, b64 = w.detach().double(), b.detach().double()
        assert w64.abs().max() <= bound * (1 + 1e-6)
        assert w64.abs().max() >= 0.98 * bound  # uniform over the whole interval
        assert abs(w64.std().item() - bound / math.sqrt(3.0)) < 0.02 * bound / math.sqrt(3.0)
        assert abs(w64.mean().item()) < 0.02 * bound
        if last:
            assert torch.equal(b, torch.zeros_like(b))
        else:
            assert b64.abs().max() <= bias_bound * (1 + 1e-6)
            assert b64.abs().max() >= 0.9 * bias_bound
    # the hidden layer 128 -> 128: 1/128, against nn.Linear's 1/sqrt(128) (sqrt(128) ~ 11.3x wider)
    assert t2a_index_linear_bound(128, 128) == pytest.approx(1.0 / 128)


def test_policy_heads_use_the_index_linear_init():
    pol = GraphPolicy(NODE_DIMS, 13, seed=0)
    for stage, actor in pol.actors.items():
        w = actor.head.weights[1]  # the hidden 128 -> 128 layer
        assert w.abs().max() <= t2a_index_linear_bound(128, 128) * (1 + 1e-6)
        assert w.abs().max() >= 0.98 * t2a_index_linear_bound(128, 128)
