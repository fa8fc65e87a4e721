"""Exported greedy policies (TorchScript, ONNX) act as the model does: the same actions and
Q-values within 1e-5, whatever the batch size; every head, dueling included."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from sb3_toss import BranchingDQN
from sb3_toss.envs.ballistic import aimed_starts_spec
from sb3_toss.envs.landing import LandingReplayBuffer
from sb3_toss.envs.toss_env import TossEnv
from sb3_toss.objects import get_object

HEADS = {
    "branching": {"head": "branching"},
    "dueling": {"head": "branching", "dueling": True},
    "sequential": {"head": "sequential"},
    "critic": {"head": "critic"},
    "critic-ballistic": {"head": "critic", "action_features": "toss-ballistic"},
    "critic-aimed": {
        "head": "critic",
        "action_features": "toss-ballistic",
        "search_starts": aimed_starts_spec(get_object("O1"), pool=4096),
    },
    "landing": {
        "head": "critic",
        "action_features": "toss-ballistic",
        "search_starts": aimed_starts_spec(get_object("O1"), pool=4096),
        "candidates": 256,
        "sweeps": 0,
        "landing": {},
    },
}


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """One model per head, weights drawn wider than at initialisation so that its values
    differ clearly between actions."""
    env = TossEnv()
    out = {}
    gen = th.Generator().manual_seed(0)
    for name, kwargs in HEADS.items():
        buffer = {"replay_buffer_class": LandingReplayBuffer} if "landing" in kwargs else {}
        model = BranchingDQN(
            "MlpPolicy", env, policy_kwargs=kwargs, buffer_size=10, seed=0, **buffer
        )
        with th.no_grad():
            for p in model.policy.parameters():
                p.normal_(0.0, 0.1, generator=gen)
        out[name] = model
    env.close()
    return out


def reference(model, obs):
    actions, _ = model.predict(obs, deterministic=True)
    with th.no_grad():
        q = model.q_net.q_values_flat(th.as_tensor(obs)).numpy()
    return actions, q


def scale(q):
    """Values of order 1 are compared to 1e-5; a landing critic's probabilities, which can be
    far smaller, to 1e-5 of their largest."""
    return min(float(np.abs(q).max()), 1.0)


def observations(n):
    return np.random.default_rng(n).uniform(-1, 1, (n, 6)).astype(np.float32)


@pytest.mark.parametrize("head", list(HEADS))
def test_torchscript_acts_like_the_model(models, head, tmp_path, run_cli):
    models[head].save(tmp_path / "m.zip")
    result = run_cli("export", tmp_path / "m.zip", "--format", "torchscript")
    assert result.returncode == 0, result.stderr
    exported = th.jit.load(str(tmp_path / "m.pt"))
    for n in (1, 33):
        obs = observations(n)
        actions, q = reference(models[head], obs)
        with th.no_grad():
            got_actions, got_q = exported(th.as_tensor(obs))
        np.testing.assert_array_equal(got_actions.numpy(), actions)
        np.testing.assert_allclose(got_q.numpy(), q, atol=1e-5 * scale(q), rtol=0)
    assert np.ptp(q) > 1e-3 * scale(q)  # the comparison can tell values apart


@pytest.mark.parametrize("value", [False, True])
def test_torchscript_keeps_the_crowd_ranker(tmp_path, run_cli, value):
    """A landing critic with a trained crowd ranker (with and without the critic's value as
    its input): the exported policy chooses as the model does, among boxes and without them."""
    env = TossEnv(observe_neighbours=True)
    kwargs = {**HEADS["landing"], "crowd": {"k": 8, "value": value}}
    model = BranchingDQN(
        "MlpPolicy", env, policy_kwargs=kwargs, buffer_size=10, seed=0,
        replay_buffer_class=LandingReplayBuffer,
    )  # fmt: skip
    gen = th.Generator().manual_seed(1)
    with th.no_grad():
        for p in model.policy.parameters():
            p.normal_(0.0, 0.1, generator=gen)
    model.q_net.crowd_ready.fill_(True)
    env.close()
    model.save(tmp_path / "m.zip")
    result = run_cli("export", tmp_path / "m.zip", "--format", "torchscript")
    assert result.returncode == 0, result.stderr
    exported = th.jit.load(str(tmp_path / "m.pt"))
    rng = np.random.default_rng(5)
    obs = rng.uniform(-1, 1, (40, 14)).astype(np.float32)
    obs[:, 4:12] = rng.integers(-1, 2, (40, 8))
    obs[:5, 4:12] = 0.0  # no box around these
    actions, _ = model.predict(obs, deterministic=True)
    with th.no_grad():
        got, _ = exported(th.as_tensor(obs))
        q_net = model.q_net
        critic = q_net._search(q_net.extract_features(th.as_tensor(obs), q_net.features_extractor))
    np.testing.assert_array_equal(got.numpy(), actions)
    # The ranker changed some choices among boxes: the comparison can tell it apart.
    alone = critic.numpy() + q_net.action_start.numpy()
    np.testing.assert_array_equal(alone[:5], actions[:5])
    assert (alone[5:] != actions[5:]).any()


def test_torchscript_keeps_the_crowd_playbook(tmp_path, run_cli):
    """The default model's playbook (here random bins): the exported policy tosses its
    entries where boxes stand beside a slot centre or at its corners alone, as the model
    does."""
    from sb3_toss.envs.toss_env import draw_grasp, make_observation

    env = TossEnv(observe_neighbours=True)
    crowd = {"k": 8, "value": True, "playbook": [4, 5], "diagonal": True}
    kwargs = {**HEADS["landing"], "crowd": crowd}
    model = BranchingDQN(
        "MlpPolicy", env, policy_kwargs=kwargs, buffer_size=10, seed=0,
        replay_buffer_class=LandingReplayBuffer,
    )  # fmt: skip
    gen = th.Generator().manual_seed(2)
    nvec = th.as_tensor(model.action_space.nvec)
    book = (th.rand(20, 5, 6, generator=gen) * nvec).long()
    for net in (model.q_net, model.q_net_target):
        net.playbook.copy_(book)
        net.crowd_ready.fill_(True)
    model.save(tmp_path / "m.zip")
    result = run_cli("export", tmp_path / "m.zip", "--format", "torchscript")
    assert result.returncode == 0, result.stderr
    exported = th.jit.load(str(tmp_path / "m.pt"))
    obj, rng = get_object("O1"), np.random.default_rng(3)
    obs = []
    for _ in range(24):
        occupancy = rng.random((4, 5)) < 0.5
        slot = (int(rng.integers(4)), int(rng.integers(5)))
        occupancy[slot] = False
        grasp = draw_grasp(obj, rng)
        obs.append(make_observation(grasp, obj, env.world.grid, slot, False, occupancy))
    obs = np.stack(obs)
    env.close()
    actions, _ = model.predict(obs, deterministic=True)
    with th.no_grad():
        got, _ = exported(th.as_tensor(obs))
        entry = model.q_net.playbook_entry(th.as_tensor(obs))
    np.testing.assert_array_equal(got.numpy(), actions)
    acts = (entry >= 0).all(dim=1).numpy()
    assert 0 < acts.sum() < len(obs)  # some slots have a box beside them, some not
    start = model.q_net.action_start.numpy()
    np.testing.assert_array_equal(actions[acts], entry.numpy()[acts] + start)


@pytest.mark.parametrize(
    "head",
    ["branching", "dueling", pytest.param("sequential", marks=pytest.mark.slow),
     pytest.param("critic", marks=pytest.mark.slow),
     pytest.param("landing", marks=pytest.mark.slow)],
)  # fmt: skip
def test_onnx_acts_like_the_model(models, head, tmp_path):
    import onnxruntime as ort

    from sb3_toss.export import export

    path = export(models[head], tmp_path / "m.onnx", "onnx")
    session = ort.InferenceSession(str(path))
    for n in (1, 33):
        obs = observations(n)
        actions, q = reference(models[head], obs)
        got_actions, got_q = session.run(None, {"obs": obs})
        np.testing.assert_array_equal(got_actions, actions)
        np.testing.assert_allclose(got_q, q, atol=1e-5 * scale(q), rtol=0)


def test_export_refuses_a_wrong_suffix(models, tmp_path, run_cli):
    models["branching"].save(tmp_path / "m.zip")
    result = run_cli("export", tmp_path / "m.zip", "--format", "onnx", "--out", tmp_path / "m.pt")
    assert result.returncode == 2 and "m.pt" in result.stderr
    assert not (tmp_path / "m.pt").exists()
