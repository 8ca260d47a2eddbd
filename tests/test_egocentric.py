"""The egocentric view (``network.view_radius``): anchored on the block the next action places against, so that
layouts that only shift the supports look the same to the networks."""

import numpy as np
import pytest
import torch

from bridge.agents.networks import EgocentricEncoder, NetworkSpec, PolicyNet, QNet, make_encoder
from bridge.sim import BridgeSim, TaskSettings
from bridge.sim import lattice as L
from bridge.sim.observation import NUM_PLANES, observation_planes

EGO = NetworkSpec(conv_layers=1, channels=8, fc_layers=1, fc_width=16, batch_norm=False, view_radius=13)
BUILD = (1, 2, 3, 2)  # up over the right support, then left along the bridge


def planes_of_episode(gap: int, right_support_x: int, actions=BUILD) -> torch.Tensor:
    """The observation before the first action and after each of ``actions``, ``(len + 1, C, S, S)``."""
    sim = BridgeSim(gap, TaskSettings(), right_support_x=right_support_x)
    planes = [observation_planes(sim).copy()]
    for d in actions:
        sim.step(d)
        planes.append(observation_planes(sim).copy())
    return torch.from_numpy(np.stack(planes))


def test_the_anchor_is_the_virtual_first_block_then_the_last_placed_block():
    encoder, _ = make_encoder(NUM_PLANES, 16, EGO)
    sim = BridgeSim(3, TaskSettings(), right_support_x=10)
    anchors, expected = [], []
    for d in (None, *BUILD):
        if d is not None:
            sim.step(d)
        planes = torch.from_numpy(observation_planes(sim).copy())[None]
        anchors.append(encoder.anchors(planes)[0].tolist())
        if sim.offsets:
            expected.append(list(sim.offsets[-1]))
        else:  # the first action places from a virtual block under the right support
            dx, dy = L.DIRECTION_OFFSETS[L.FIRST_DIRECTION]
            expected.append([10 - 1 - dx, -dy])
    assert anchors == expected


def test_the_anchor_is_the_lowest_row_and_the_lowest_column_of_the_marked_cells_on_any_planes():
    """Against the definition written out cell by cell, on random planes: some with no last block (then the right
    support's cells, shifted to the virtual first block), some with nothing marked at all (``side``)."""
    from bridge.sim.observation import LAST_BLOCK_PLANES, REGION_PLANES, SUPPORT_PLANES

    encoder, _ = make_encoder(NUM_PLANES, 16, EGO)
    generator = torch.Generator().manual_seed(0)
    planes = (torch.rand(200, NUM_PLANES, 16, 16, generator=generator) < 0.03).float()
    planes[:80, LAST_BLOCK_PLANES] = 0
    planes[:20] = 0
    first_from = encoder._first_from.tolist()
    for b, got in enumerate(encoder.anchors(planes).tolist()):
        last = (planes[b, LAST_BLOCK_PLANES] > 0).any(0)
        cells = last if last.any() else ((planes[b, SUPPORT_PLANES] > 0) & (planes[b, REGION_PLANES] > 0.25)).any(0)
        xs, ys = torch.nonzero(cells, as_tuple=True)
        lowest = [int(xs.min()) if len(xs) else 16, int(ys.min()) if len(ys) else 16]
        assert got == (lowest if last.any() else [lowest[0] + first_from[0], lowest[1] + first_from[1]]), b


def test_two_layouts_of_a_gap_look_the_same_wherever_both_are_on_the_grid():
    encoder, size = make_encoder(NUM_PLANES, 16, EGO)
    width = 2 * EGO.view_radius + 1
    assert size == (EGO.channels + 1) * width**2
    with torch.no_grad():
        near, far = (encoder(planes_of_episode(3, x)).reshape(-1, EGO.channels + 1, width, width) for x in (10, 14))
    on_grid = (near[:, -1] > 0) & (far[:, -1] > 0)
    assert on_grid.sum() > 0.6 * (near[:, -1] > 0).sum()  # most of the view is shared (71 % here)
    features_differ = (near[:, :-1] != far[:, :-1]).any(1)
    assert not (features_differ & on_grid).any()
    # In grid coordinates, the plain encoder's, the two layouts are different pictures at every step.
    plain, _ = make_encoder(NUM_PLANES, 16, NetworkSpec(**{**EGO.__dict__, "view_radius": None}))
    with torch.no_grad():
        assert ((plain(planes_of_episode(3, 10)) != plain(planes_of_episode(3, 14))).any(1)).all()


def test_outside_the_grid_the_view_is_zero_and_marked_so():
    encoder, _ = make_encoder(NUM_PLANES, 16, EGO)
    width = 2 * EGO.view_radius + 1
    with torch.no_grad():
        view = encoder(planes_of_episode(3, 14)).reshape(-1, EGO.channels + 1, width, width)
    outside = view[:, -1] == 0
    assert outside.any() and (view[:, :-1].abs().sum(1)[outside] == 0).all()
    assert ((view[:, -1] > 0).sum((1, 2)) <= 14 * 14).all()  # at most the whole 14×14 output of the convolution


def test_policy_and_q_networks_take_the_egocentric_view():
    obs = planes_of_episode(5, 12)
    mask = torch.ones(len(obs), 6, dtype=torch.bool)
    policy, q = PolicyNet(NUM_PLANES, 16, EGO), QNet(NUM_PLANES, 16, EGO)
    assert isinstance(policy.encoder, EgocentricEncoder) and isinstance(q.encoder, EgocentricEncoder)
    assert policy(obs, mask)[0].shape == (len(obs), 6) and q(obs).shape == (len(obs), 6)
    assert q(obs.reshape(1, *obs.shape)).shape == (1, len(obs), 6)  # leading batch dimensions


@pytest.mark.parametrize("radius", [0, -2, True, 1.5])
def test_a_bad_view_radius_is_a_clear_error(radius):
    with pytest.raises(ValueError, match="network.view_radius must be null"):
        NetworkSpec(view_radius=radius)



def test_a_window_clear_of_the_grids_edges_gives_the_same_action_values_on_every_layout():
    narrow = NetworkSpec(**{**EGO.__dict__, "view_radius": 2})
    policy, q = PolicyNet(NUM_PLANES, 16, narrow), QNet(NUM_PLANES, 16, narrow)
    plain = PolicyNet(NUM_PLANES, 16, NetworkSpec(**{**EGO.__dict__, "view_radius": None}))
    first, second = planes_of_episode(3, 9), planes_of_episode(3, 11)
    mask = torch.ones(len(first), 6, dtype=torch.bool)
    with torch.no_grad():
        assert torch.equal(policy(first, mask)[0], policy(second, mask)[0])
        assert torch.equal(q(first), q(second))
        assert not torch.allclose(plain(first, mask)[0], plain(second, mask)[0])
