"""Discrete SAC: networks, masks, the lower bound, checkpoints, and that learning improves the policy."""

import dataclasses

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import ExplorationType, set_exploration_type

from bridge.agents.evaluate import evaluate, policy_logits
from bridge.agents.networks import NetworkSpec, PolicyNet, QNet
from bridge.agents.sac import SACAgent, SACConfig
from bridge.agents.training import ForwardTrainer, TrainConfig
from bridge.envs import BridgeEnv
from bridge.envs.bridge_env import MaskedRandomPolicy
from bridge.sim import TaskSettings
from bridge.sim.observation import NUM_PLANES

GAP_1 = TaskSettings(gaps=(1,))
TINY = NetworkSpec(conv_layers=1, channels=8, fc_layers=1, fc_width=32, batch_norm=False)


def tiny_agent(**sac):
    cfg = dict(batch_size=32, warmup=32, buffer_capacity=5000, lr=1e-3, tau=0.01)
    cfg.update(sac)
    return SACAgent(NUM_PLANES, 16, TINY, SACConfig(**cfg))


def random_transitions(n_steps=20, envs=4, seed=0, settings=None):
    env = BridgeEnv(batch_size=(envs,), settings=settings, seed=seed)
    return env.rollout(n_steps, MaskedRandomPolicy(seed), break_when_any_done=False).reshape(-1)


def test_paper_network_shrinks_the_planes_to_six_by_six_and_outputs_six_values():
    spec = NetworkSpec()  # the report's Table 5
    policy, q = PolicyNet(NUM_PLANES, 16, spec), QNet(NUM_PLANES, 16, spec)
    obs = torch.randn(3, NUM_PLANES, 16, 16)
    mask = torch.ones(3, 6, dtype=torch.bool)
    assert policy.encoder(obs).shape == (3, 64 * 6 * 6)
    assert policy(obs, mask)[0].shape == (3, 6) and q(obs).shape == (3, 6)
    assert sum(isinstance(m, torch.nn.Conv2d) for m in policy.encoder) == 5
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in policy.encoder) == 5


def test_too_many_convolutions_are_refused_with_the_allowed_range():
    with pytest.raises(ValueError, match=r"conv_layers=8 shrinks 16×16 planes to nothing; allowed: 0\.\.7"):
        PolicyNet(NUM_PLANES, 16, NetworkSpec(conv_layers=8))


def test_dueling_q_is_value_plus_centred_advantage():
    q = QNet(NUM_PLANES, 16, TINY)
    obs = torch.randn(5, NUM_PLANES, 16, 16)
    raw = q.head(q.encoder(obs))
    expected = raw[:, :1] + raw[:, 1:] - raw[:, 1:].mean(-1, keepdim=True)
    torch.testing.assert_close(q(obs), expected)


@pytest.mark.parametrize("greedy", [True, False])
def test_actor_never_picks_a_masked_direction(greedy):
    agent = tiny_agent()
    gen = torch.Generator().manual_seed(0)
    mask = torch.rand(500, 6, generator=gen) < 0.4
    mask[torch.arange(500), torch.randint(0, 6, (500,), generator=gen)] = True
    td = TensorDict({"observation": torch.randn(500, NUM_PLANES, 16, 16), "action_mask": mask}, batch_size=[500])
    mode = ExplorationType.DETERMINISTIC if greedy else ExplorationType.RANDOM
    with set_exploration_type(mode), torch.no_grad():
        actions = agent.actor(td)["action"]
    assert mask[torch.arange(500), actions].all()


@pytest.mark.parametrize("batch_norm", [False, True])
def test_first_updates_are_finite_with_masked_actions(batch_norm):
    spec = NetworkSpec(conv_layers=1, channels=8, fc_layers=1, fc_width=16, batch_norm=batch_norm)
    agent = SACAgent(NUM_PLANES, 16, spec, SACConfig(batch_size=32, warmup=32, buffer_capacity=1000))
    agent.store(random_transitions())
    before = [p.clone() for p in agent.loss.actor_network_params.flatten_keys().values()]
    for _ in range(3):
        losses = agent.update()
        assert all(np.isfinite(v) for v in losses.values()), losses
    after = list(agent.loss.actor_network_params.flatten_keys().values())
    assert any(not torch.equal(a, b) for a, b in zip(before, after))


def test_lower_bound_clamps_the_critic_target():
    data = random_transitions()
    data.set(("next", "reward"), torch.full_like(data.get(("next", "reward")), -50.0))
    bounded, free = tiny_agent(target_lower_bound=-2.0), tiny_agent(target_lower_bound=None)
    free.loss.load_state_dict(bounded.loss.state_dict())
    with torch.no_grad():
        assert bounded.loss._compute_target(data).min() >= -2.0
        assert free.loss._compute_target(data).min() < -40.0


def test_a_lower_bound_that_follows_the_rewards_is_the_lowest_stored_reward(tmp_path):
    """``lowest_reward``: the bound is the lowest reward stored, lowered as transitions come, recomputed from the
    whole buffer when it is relabelled or reloaded, and the critic's target is clamped there, not at −2."""
    agent = tiny_agent(target_lower_bound="lowest_reward")
    assert agent.target_lower_bound is None  # nothing stored: no bound yet
    data = random_transitions()
    rewards = torch.linspace(-3.0, 1.0, data.numel()).reshape(data.get(("next", "reward")).shape)
    data.set(("next", "reward"), rewards)
    agent.store(data)
    assert agent.target_lower_bound == pytest.approx(-3.0)
    lower = random_transitions(seed=1)
    lower.set(("next", "reward"), torch.full_like(lower.get(("next", "reward")), -7.0))
    agent.store(lower)
    assert agent.target_lower_bound == pytest.approx(-7.0)
    with torch.no_grad():
        targets = agent.loss._compute_target(lower)
    assert targets.min() >= -7.0 - 1e-6 and targets.min() < -2.0  # a fixed −2 would have lifted these
    agent.relabel(lambda features, observation: -0.5 + 0.1 * features[..., 0])
    relabelled = agent.buffer.storage._storage.get(("next", "reward"))[: len(agent.buffer)]
    assert agent.target_lower_bound == pytest.approx(float(relabelled.min())) and agent.target_lower_bound > -1.0
    agent.save_buffer(tmp_path / "buffer")
    reloaded = tiny_agent(target_lower_bound="lowest_reward")
    reloaded.load_buffer(tmp_path / "buffer")
    assert reloaded.target_lower_bound == pytest.approx(agent.target_lower_bound)
    assert tiny_agent(target_lower_bound=-2.0).target_lower_bound == -2.0  # a number stays what it is


def test_an_unknown_lower_bound_is_refused_with_the_allowed_values():
    with pytest.raises(ValueError, match=r"agent\.sac\.target_lower_bound='lowest'.*a number, null or 'lowest_reward'"):
        SACConfig(target_lower_bound="lowest")


BATCH_NORM_STATISTICS = ("running_mean", "running_var", "num_batches_tracked")


@pytest.mark.parametrize("batch_norm", [False, True])
@pytest.mark.parametrize("lower_bound", [-2.0, None])
def test_direct_forward_gives_torchrl_losses_and_gradients(batch_norm, lower_bound):
    """The direct forward is DiscreteSACLoss's: the same losses and gradients, bit for bit, with masked actions,
    terminal transitions and the lower bound (rewards of −50 put most targets under it)."""
    from bridge.agents.replay import compact, expand

    spec = NetworkSpec(conv_layers=1, channels=8, fc_layers=1, fc_width=16, batch_norm=batch_norm)
    data = random_transitions(n_steps=30, envs=8)
    data.set(("next", "reward"), torch.where(torch.rand(data.shape) < 0.3, -50.0, data.get(("next", "reward")).squeeze(-1))[:, None])
    batch = expand(compact(data[:64].select(*SACAgent.stored_keys()).clone()))
    assert batch.get(("next", "terminated")).any() and not batch.get("action_mask").all()
    direct, reference = (SACAgent(NUM_PLANES, 16, spec, SACConfig(batch_size=64, target_lower_bound=lower_bound))
                         for _ in range(2))
    reference.loss.load_state_dict(direct.loss.state_dict())
    results = []
    for forward, agent in ((direct.loss.forward, direct), (reference.loss.reference_forward, reference)):
        agent.loss.train()
        losses = forward(batch.clone())
        (losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]).backward()
        results.append((losses, [p.grad for p in agent.loss.parameters()], agent.loss.state_dict()))
    (losses, grads, state), (expected, expected_grads, expected_state) = results
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"):
        assert torch.equal(losses[key], expected[key]), key
    assert sum(g is not None for g in grads) >= 6
    assert all((a is None and b is None) or torch.equal(a, b) for a, b in zip(grads, expected_grads))
    # torchrl evaluates the critics a second time, detached, for the actor loss; with batch norm in training mode
    # that second pass moves the critics' running statistics once more. The direct forward evaluates them once.
    for key, value in state.items():
        if not (batch_norm and key.startswith("qvalue_network_params") and key.endswith(BATCH_NORM_STATISTICS)):
            assert torch.equal(value, expected_state[key]), key
    if batch_norm:
        assert state["qvalue_network_params.module.encoder.1.num_batches_tracked"].tolist() == [1, 1]
        assert expected_state["qvalue_network_params.module.encoder.1.num_batches_tracked"].tolist() == [2, 2]


def test_direct_forward_refuses_networks_it_does_not_know():
    from bridge.agents.sac import make_actor
    from bridge.agents.sac_loss import BoundedDiscreteSACLoss

    other = TensorDictModule(torch.nn.Linear(4, 6), in_keys=["observation"], out_keys=["action_value"])
    with pytest.raises(TypeError, match="around one QNet"):
        BoundedDiscreteSACLoss(make_actor(NUM_PLANES, 16, TINY), other, action_space="categorical", num_actions=6)


def test_soft_target_update_moves_targets_towards_the_critics():
    agent = tiny_agent(tau=0.5)
    agent.store(random_transitions())
    target = [p.clone() for p in agent.loss.target_qvalue_network_params.flatten_keys().values()]
    agent.update()
    moved = list(agent.loss.target_qvalue_network_params.flatten_keys().values())
    assert any(not torch.equal(a, b) for a, b in zip(target, moved))


def test_fused_soft_update_is_torchrls_bit_for_bit():
    from torchrl.objectives import SoftUpdate

    fused, reference = tiny_agent(tau=0.1), tiny_agent(tau=0.1)
    reference.loss.load_state_dict(fused.loss.state_dict())
    reference.target_updater = SoftUpdate(reference.loss, tau=0.1)
    with torch.no_grad():  # critics away from their targets, as after some updates
        for agent in (fused, reference):
            for p in agent.loss.qvalue_network_params.flatten_keys().values():
                p.add_(torch.linspace(-1.0, 1.0, p.numel()).reshape(p.shape))
    fused.loss.load_state_dict({k: v.clone() for k, v in fused.loss.state_dict().items()})  # as a resume does
    before = {k: v.clone() for k, v in fused.loss.state_dict().items()}
    for _ in range(3):
        fused.target_updater.step()
        reference.target_updater.step()
    state, expected = fused.loss.state_dict(), reference.loss.state_dict()
    targets = [k for k in state if k.startswith("target_qvalue")]
    assert targets and all(torch.equal(state[k], expected[k]) for k in state)
    assert all(not torch.equal(state[k], before[k]) for k in targets)  # every target moved


def test_replay_buffer_stores_observations_compactly_and_returns_them_exactly():
    agent = tiny_agent(batch_size=16)
    # μ drawn per episode: the friction plane is no multiple of ½ and must come back exactly too.
    data = random_transitions(settings=TaskSettings(friction_range=(0.5, 0.7)))
    agent.store(data)
    assert agent.buffer.storage._storage.get("observation").dtype == torch.int8
    sample = agent.buffer.sample()
    from bridge.agents.replay import expand

    obs, after = expand(sample)["observation"], sample["next", "observation"]
    originals = {tuple(o.flatten().tolist()) for o in data["observation"][:, :, ::3, ::3]}
    assert obs.dtype == torch.float32 and after.dtype == torch.float32
    assert all(tuple(o.flatten().tolist()) in originals for o in obs[:, :, ::3, ::3])
    frictions = obs[:, NUM_PLANES - 1]
    assert len(set(frictions[:, 0, 0].tolist())) > 1 and ((frictions > 0.5) & (frictions < 0.7)).all()


def test_replay_batches_are_the_sampled_rows_and_convolve_channels_last():
    agent = tiny_agent(batch_size=16)
    agent.store(random_transitions(settings=TaskSettings(friction_range=(0.5, 0.7))))
    stored = agent.buffer.storage._storage[: len(agent.buffer)]
    index = torch.tensor([5, 0, 5, len(agent.buffer) - 1, 17])
    rows = agent.buffer.storage.get(index)
    for key in stored.keys(include_nested=True, leaves_only=True):
        assert torch.equal(rows.get(key), stored.get(key)[index]), key  # torchrl's own indexing
    from bridge.agents.replay import expand

    batch = expand(agent.buffer.sample())
    for key in ("observation", ("next", "observation")):
        planes = batch.get(key)
        assert planes.shape[1:] == (NUM_PLANES, 16, 16) and planes.is_contiguous(memory_format=torch.channels_last)


def test_channels_last_first_convolution_computes_the_plain_convolution():
    from bridge.agents.networks import ChannelsLastConv2d

    encoder = PolicyNet(NUM_PLANES, 16, NetworkSpec()).encoder
    convolutions = [m for m in encoder if isinstance(m, torch.nn.Conv2d)]
    assert type(convolutions[0]) is ChannelsLastConv2d and all(type(m) is torch.nn.Conv2d for m in convolutions[1:])
    torch.manual_seed(0)
    fast = ChannelsLastConv2d(NUM_PLANES, 8, kernel_size=3)
    plain = torch.nn.Conv2d(NUM_PLANES, 8, kernel_size=3)
    plain.load_state_dict(fast.state_dict())
    planes = (torch.rand(32, NUM_PLANES, 16, 16) > 0.7).float()
    for given in (planes, planes.contiguous(memory_format=torch.channels_last)):
        out = fast(given)
        assert out.is_contiguous()
        torch.testing.assert_close(out, plain(planes), rtol=1e-6, atol=1e-6)
        weights = [torch.autograd.grad(m(given).square().sum(), m.weight)[0] for m in (fast, plain)]
        torch.testing.assert_close(*weights, rtol=1e-4, atol=1e-4)  # float32 sums over 32 × 14 × 14 in two orders


def test_copies_of_a_network_vmapped_over_their_own_planes_compute_each_copys_output():
    # Stacked copies, each on its own batch (seeds' networks together): the first convolution cannot ask vmap's
    # batched planes for channels-last memory and convolves them in the plain layout, to the same numbers.
    import copy

    spec = NetworkSpec(conv_layers=1, channels=8, fc_layers=1, fc_width=32, batch_norm=False)
    torch.manual_seed(0)
    nets = [QNet(NUM_PLANES, 16, spec) for _ in range(3)]
    planes = (torch.rand(3, 20, NUM_PLANES, 16, 16) > 0.7).float()
    params, buffers = torch.func.stack_module_state(nets)
    skeleton = copy.deepcopy(nets[0]).to("meta")
    out = torch.func.vmap(lambda p, b, x: torch.func.functional_call(skeleton, (p, b), (x,)))(params, buffers, planes)
    torch.testing.assert_close(out, torch.stack([net(x) for net, x in zip(nets, planes)]), rtol=1e-5, atol=1e-5)


def test_a_buffer_saved_with_planes_first_loads_as_it_was(tmp_path):
    agent = tiny_agent()
    agent.store(random_transitions())
    agent.save_buffer(tmp_path / "new")
    # The layout of buffers saved before observations were stored planes last: (C, H, W), and no layout key.
    old = TensorDict.load_memmap(str(tmp_path / "new" / "transitions")).clone()
    for key in ("observation", ("next", "observation")):
        old.set(key, old.get(key).movedim(-1, -3).contiguous())
    (tmp_path / "old").mkdir()
    old.memmap(str(tmp_path / "old" / "transitions"))
    meta = torch.load(tmp_path / "new" / "cursor.pt")
    torch.save({"count": meta["count"], "cursor": meta["cursor"]}, tmp_path / "old" / "cursor.pt")
    for folder in ("new", "old"):
        loaded = tiny_agent()
        loaded.load_buffer(tmp_path / folder)
        assert (loaded.buffer.storage._storage[: len(loaded.buffer)] == agent.buffer.storage._storage[: len(agent.buffer)]).all(), folder


@pytest.mark.slow
def test_checkpoint_round_trip_continues_the_counts(tmp_path):
    def trainer(agent):
        return ForwardTrainer(
            agent, lambda s: BridgeEnv(batch_size=(4,), settings=GAP_1, seed=s),
            TrainConfig(total_frames=128, frames_per_batch=32, eval_every=0, eval_episodes=1, checkpoint_every=64),
            GAP_1, checkpoint_path=tmp_path, seed=0,
        )

    first = trainer(tiny_agent())
    first.run()
    assert (tmp_path / "checkpoint.pt").exists()
    second = trainer(tiny_agent())
    assert second.load_checkpoint()
    assert second.progress.frames == first.progress.frames == 128
    assert second.agent.num_updates == first.agent.num_updates > 0
    assert len(second.agent.buffer) == len(first.agent.buffer)
    for a, b in zip(first.agent.loss.state_dict().values(), second.agent.loss.state_dict().values()):
        torch.testing.assert_close(a, b)


@pytest.mark.slow
def test_training_on_gap_one_beats_random_play():
    torch.manual_seed(0)
    # The default agent's network (one convolution of 8 channels, one hidden layer of 32): on seeds 0–2 it bridges
    # gap 1 greedily after 1 500 transitions and samples a bridge in 0.96–0.99 of its episodes.
    agent = SACAgent(NUM_PLANES, 16, NetworkSpec(conv_layers=1, channels=8, fc_layers=1, fc_width=32, batch_norm=False),
                     SACConfig(batch_size=64, warmup=256, buffer_capacity=20000, lr=1e-3, tau=0.01, updates_per_step=0.5))
    logits = policy_logits(agent.actor)
    before = evaluate(logits, GAP_1, episodes_per_gap=200, greedy=False, seed=1)[1].success_rate
    trainer = ForwardTrainer(
        agent, lambda s: BridgeEnv(batch_size=(8,), settings=GAP_1, seed=s),
        TrainConfig(total_frames=1500, frames_per_batch=32, eval_every=0, eval_episodes=1, stop_at_success=None),
        GAP_1, seed=0,
    )
    trainer.run()
    greedy = evaluate(logits, GAP_1, episodes_per_gap=1, greedy=True)[1].success_rate
    sampled = evaluate(logits, GAP_1, episodes_per_gap=200, greedy=False, seed=1)[1].success_rate
    assert before < 0.35  # an untrained policy is about as good as random play (0.24)
    assert greedy == 1.0
    assert sampled > before + 0.3


def scripted_probes(monkeypatch, means):
    """Make the trainer's probe report ``means`` (one a probe, the same on every gap), and count the probes."""
    import bridge.agents.training as training
    from bridge.agents.evaluate import GapEvaluation

    played = []

    def probe(logits_fn, settings, episodes_per_gap, **kwargs):
        value = means[min(len(played), len(means) - 1)]
        played.append(value)
        return {g: GapEvaluation(g, episodes_per_gap, value, 0.0, 0.0, 1.0) for g in settings.gaps}

    monkeypatch.setattr(training, "evaluate", probe)
    return played


def plateau_trainer(patience, checkpoint_path=None, total_frames=640):
    return ForwardTrainer(
        tiny_agent(), lambda s: BridgeEnv(batch_size=(4,), settings=GAP_1, seed=s),
        TrainConfig(total_frames=total_frames, frames_per_batch=32, eval_every=32, eval_episodes=1,
                    checkpoint_every=10**6, stop_at_success=0.95, patience=patience),
        GAP_1, checkpoint_path=checkpoint_path, seed=0)


@pytest.mark.slow
def test_patience_stops_a_training_whose_probe_stopped_rising_and_not_one_still_rising(monkeypatch):
    played = scripted_probes(monkeypatch, [0.2, 0.5, 0.5, 0.4, 0.5, 0.5, 0.9])  # best 0.5 at the second probe
    stuck = plateau_trainer(patience=96).run()
    assert stuck.plateaued and not stuck.solved
    assert (stuck.best_probe, stuck.best_probe_frames) == (0.5, 64)
    assert stuck.frames == 64 + 96 and len(played) == 5  # three probes after the best, none above it

    played = scripted_probes(monkeypatch, [i / 40 for i in range(20)])
    rising = plateau_trainer(patience=96).run()
    assert not rising.plateaued and rising.frames == 640  # a new best at every probe: the whole budget

    played = scripted_probes(monkeypatch, [0.5])
    patient = plateau_trainer(patience=None).run()
    assert not patient.plateaued and patient.frames == 640 and len(played) == 20


@pytest.mark.slow
def test_a_resumed_training_remembers_its_best_probe(tmp_path, monkeypatch):
    scripted_probes(monkeypatch, [0.5, 0.3])
    first = plateau_trainer(patience=96, checkpoint_path=tmp_path, total_frames=96)
    first.run()
    assert first.progress.best_probe_frames == 32 and not first.progress.plateaued  # 64 transitions since
    scripted_probes(monkeypatch, [0.3])
    resumed = plateau_trainer(patience=96, checkpoint_path=tmp_path)
    assert resumed.load_checkpoint()
    done = resumed.run()
    assert done.plateaued and done.frames == 32 + 96  # counted from the first run's best, not from the restart


@pytest.mark.parametrize("patience", [0, -5, 2.5, "soon", True])
def test_a_patience_that_is_not_a_positive_count_is_refused_with_what_is_allowed(patience):
    from bridge.checks import ConfigError, check_values
    from bridge.rlhf.loop import RLHFConfig

    with pytest.raises(ValueError, match=r"^patience=.*allowed are a positive whole number of transitions, or null"):
        TrainConfig(patience=patience)
    with pytest.raises(ValueError, match=r"^patience=.*allowed are a positive whole number"):  # the final training's
        dataclasses.replace(RLHFConfig().final, patience=patience)
    for block in ("train", "final_train"):  # and before any work, naming the key of either
        with pytest.raises(ConfigError, match=rf"^{block}\.patience=.*allowed: an integer ≥ 1 or null"):
            check_values({block: {"patience": patience}})
