import textwrap

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnvWrapper
from torch.nn import functional as F

from sb3_toss.bdqn import BranchingDQN, BranchingDQNPolicy, BranchingQNetwork, MlpPolicy
from sb3_toss.bdqn.policies import dueling_aggregate

SMALL_NVEC = (3, 4, 2)
LEARN_NVEC = (5, 4, 3, 6, 2, 7)
TOSS_NVEC = (28, 22, 16, 21, 15, 18)


class IdentityMultiDiscreteEnv(gym.Env):
    """
    The observation is a one-hot code of a target sub-action per factor; the reward is the
    fraction of factors whose sub-action equals its target.
    """

    def __init__(
        self,
        nvec: tuple[int, ...] = SMALL_NVEC,
        ep_length: int = 1,
        start: tuple[int, ...] | None = None,
    ) -> None:
        self.nvec = np.asarray(nvec, dtype=np.int64)
        self.start = np.zeros_like(self.nvec) if start is None else np.asarray(start, np.int64)
        self.action_space = spaces.MultiDiscrete(self.nvec, start=self.start)
        self.observation_space = spaces.Box(0.0, 1.0, (int(self.nvec.sum()),), np.float32)
        self.ep_length = ep_length
        self._t = 0
        self.target = self.start.copy()

    def observe(self, targets: np.ndarray) -> np.ndarray:
        """One-hot observations for targets of shape (n_factors,) or (batch, n_factors)."""
        targets = np.atleast_2d(targets) - self.start
        obs = np.zeros((len(targets), int(self.nvec.sum())), dtype=np.float32)
        offsets = np.concatenate([[0], np.cumsum(self.nvec)[:-1]])
        obs[np.arange(len(targets))[:, None], offsets + targets] = 1.0
        return obs

    def sample_targets(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self.start + rng.integers(self.nvec, size=(n, len(self.nvec)))

    def _new_obs(self) -> np.ndarray:
        self.target = self.sample_targets(1, self.np_random)[0]
        return self.observe(self.target)[0]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._t = 0
        return self._new_obs(), {}

    def step(self, action):
        reward = float(np.mean(np.asarray(action) == self.target))
        self._t += 1
        return self._new_obs(), reward, self._t >= self.ep_length, False, {}


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    # These networks are too small to gain from intra-op threads, and on a busy machine the
    # extra OpenMP thread mostly spins; restored afterwards for the other test modules.
    previous = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(previous)


def small_model(env=None, **kwargs) -> BranchingDQN:
    params = dict(
        learning_starts=50,
        buffer_size=2_000,
        target_update_interval=100,
        policy_kwargs=dict(net_arch=[32, 32]),
        seed=0,
        device="cpu",
    )
    if "policy_kwargs" in kwargs:
        params["policy_kwargs"].update(kwargs.pop("policy_kwargs"))
    params.update(kwargs)
    if env is None:
        env = IdentityMultiDiscreteEnv(ep_length=5)
    return BranchingDQN("MlpPolicy", env, **params)


def fixed_obs(n: int = 16, nvec=SMALL_NVEC, seed: int = 123) -> np.ndarray:
    env = IdentityMultiDiscreteEnv(nvec)
    return env.observe(env.sample_targets(n, np.random.default_rng(seed)))


def assert_valid_actions(actions: np.ndarray, space: spaces.MultiDiscrete) -> None:
    assert actions.dtype == np.int64
    assert np.all(actions >= space.start)
    assert np.all(actions < space.start + space.nvec)


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"policy_kwargs": {"dueling": True}},
        {"td_target": "independent"},
        {"branch_exploration": "independent"},
        {"policy_kwargs": {"dueling": True}, "td_target": "independent", "n_steps": 3},
        {"policy_kwargs": {"head": "sequential"}},
        {"policy_kwargs": {"head": "sequential", "head_arch": [16]}, "n_steps": 3},
        {"policy_kwargs": {"head": "sequential", "prefix_code": "value"}},
        {"policy_kwargs": {"head": "critic", "candidates": 64}},
        {"policy_kwargs": {"head": "critic", "sweeps": 0}, "n_steps": 3, "gamma": 0.0},
        {"policy_kwargs": {"head": "critic", "n_critics": 2}},
    ],
)
def test_run(kwargs):
    model = small_model(**kwargs)
    model.learn(300)
    assert model._n_updates > 0
    actions, _ = model.predict(fixed_obs(), deterministic=True)
    assert actions.shape == (16, len(SMALL_NVEC))
    assert_valid_actions(actions, model.action_space)
    if kwargs.get("policy_kwargs", {}).get("dueling"):
        assert model.q_net.value_head is not None
    else:
        assert model.q_net.value_head is None


def test_defaults_are_the_papers():
    model = BranchingDQN("MlpPolicy", IdentityMultiDiscreteEnv(TOSS_NVEC), device="cpu")
    assert model.learning_rate == 1e-3
    assert model.batch_size == 64
    assert model.gamma == 0.8
    assert model.q_net.net_arch == [256, 256]
    assert [m.out_features for m in model.q_net.torso if isinstance(m, th.nn.Linear)] == [256, 256]
    assert isinstance(model.q_net.torso[1], th.nn.ReLU)
    assert model.q_net.heads.out_features == sum(TOSS_NVEC) == 120
    assert model.td_target == "mean"
    assert model.branch_exploration == "joint"
    # Linear decay over the whole run: halfway through, epsilon is halfway.
    assert model.exploration_schedule(1.0) == pytest.approx(0.95)
    assert model.exploration_schedule(0.5) == pytest.approx(0.5)
    assert model.exploration_schedule(0.0) == pytest.approx(0.05)
    q = model.q_net(model.policy.obs_to_tensor(fixed_obs(3, TOSS_NVEC))[0])
    assert q.shape == (3, 6, 28)
    # Padding beyond nvec[d] is -inf so it never wins an argmax.
    assert th.isneginf(q[:, 5, 18:]).all() and th.isfinite(q[:, 5, :18]).all()
    assert MlpPolicy is BranchingDQNPolicy and isinstance(model.policy, BranchingDQNPolicy)
    assert isinstance(model.q_net, BranchingQNetwork)


def test_predict_shapes_and_bounds():
    env = IdentityMultiDiscreteEnv((3, 4, 2), start=(1, -2, 5))
    model = small_model(env)
    obs = env.observe(np.array([2, 0, 6]))[0]
    for deterministic in (True, False):
        model.exploration_rate = 1.0
        single, _ = model.predict(obs, deterministic=deterministic)
        assert single.shape == (3,)
        assert_valid_actions(single, env.action_space)
        batch, _ = model.predict(np.stack([obs] * 7), deterministic=deterministic)
        assert batch.shape == (7, 3)
        assert_valid_actions(batch, env.action_space)
    # Training with a non-zero start must map stored actions back to the right columns.
    model.learn(200)
    actions, _ = model.predict(np.stack([obs] * 50), deterministic=False)
    assert_valid_actions(actions, env.action_space)


def test_exploration_modes():
    nvec = (4, 5, 6)
    obs = np.repeat(fixed_obs(1, nvec), 4000, axis=0)
    n = len(nvec)
    joint = small_model(IdentityMultiDiscreteEnv(nvec))
    independent = small_model(IdentityMultiDiscreteEnv(nvec), branch_exploration="independent")
    for model in (joint, independent):
        greedy, _ = model.predict(obs[:1], deterministic=True)
        model.exploration_rate = 0.0
        assert np.array_equal(
            model.predict(obs, deterministic=False)[0], np.repeat(greedy, 4000, 0)
        )
        model.exploration_rate = 0.5
        assert np.array_equal(model.predict(obs, deterministic=True)[0], np.repeat(greedy, 4000, 0))

    eps = 0.5
    # joint: the whole action is greedy with prob (1 - eps) + eps * prod(1/n)
    actions, _ = joint.predict(obs, deterministic=False)
    greedy, _ = joint.predict(obs[:1], deterministic=True)
    all_greedy = np.all(actions == greedy, axis=1).mean()
    assert all_greedy == pytest.approx((1 - eps) + eps / np.prod(nvec), abs=0.04)
    # independent: each branch is greedy with prob (1 - eps) + eps / n_d, independently
    actions, _ = independent.predict(obs, deterministic=False)
    greedy, _ = independent.predict(obs[:1], deterministic=True)
    per_branch = (actions == greedy).mean(axis=0)
    expected = (1 - eps) + eps / np.asarray(nvec)
    np.testing.assert_allclose(per_branch, expected, atol=0.04)
    all_greedy = np.all(actions == greedy, axis=1).mean()
    assert all_greedy == pytest.approx(np.prod(expected), abs=0.04)
    assert n == actions.shape[1]


def test_local_noise_steps_around_the_greedy_action():
    """A rounded N(0, sigma) step on every factor, clipped to the bins; none when acting
    deterministically."""
    nvec = (12, 13, 14)
    obs = np.repeat(fixed_obs(1, nvec), 20000, axis=0)
    model = small_model(IdentityMultiDiscreteEnv(nvec), local_noise=1.0)
    model.exploration_rate = 0.0
    greedy, _ = model.predict(obs[:1], deterministic=True)
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], np.repeat(greedy, len(obs), 0)
    )
    actions, _ = model.predict(obs, deterministic=False)
    assert (actions >= 0).all() and (actions < np.asarray(nvec)).all()
    # Away from the edges a factor keeps its bin when |N(0, 1)| < 0.5: probability 0.383,
    # and moves by one when 0.5 <= |x| < 1.5: 0.483.
    interior = [d for d, n in enumerate(nvec) if 1 < greedy[0, d] < n - 2]
    assert interior, greedy  # the check below needs a factor away from the edges
    for d in interior:
        step = np.abs(actions[:, d] - greedy[0, d])
        assert (step == 0).mean() == pytest.approx(0.383, abs=0.02)
        assert (step == 1).mean() == pytest.approx(0.483, abs=0.02)
    with pytest.raises(ValueError, match="local_noise=-1"):
        small_model(local_noise=-1.0)


class RecordCallback(BaseCallback):
    """Records epsilon and actions at every step and the loss of every training round."""

    def __init__(self) -> None:
        super().__init__()
        self.eps: list[float] = []
        self.actions: list[np.ndarray] = []
        self.losses: list[float] = []

    def _on_rollout_start(self) -> None:
        # Runs after the previous train() and before this rollout's logger dump.
        loss = self.model.logger.name_to_value.get("train/loss")
        if loss is not None:
            self.losses.append(float(loss))

    def _on_step(self) -> bool:
        self.eps.append(self.model.exploration_rate)
        self.actions.append(self.locals["actions"].copy())
        return True


class GreedyRecordCallback(BaseCallback):
    """Records epsilon, the action taken and the greedy action for the same observation."""

    def __init__(self) -> None:
        super().__init__()
        self.eps: list[float] = []
        self.taken_greedy: list[bool] = []

    def _on_step(self) -> bool:
        self.eps.append(self.model.exploration_rate)
        # _last_obs is still the observation the action was chosen for, and no training has
        # happened in between, so this is the greedy action the policy had at that moment.
        greedy, _ = self.model.predict(self.model._last_obs, deterministic=True)
        self.taken_greedy.append(bool(np.all(self.locals["actions"] == greedy)))
        return True


def test_exploration_follows_epsilon_during_learn():
    model = small_model(exploration_initial_eps=0.9, exploration_final_eps=0.1, buffer_size=1000)
    record = GreedyRecordCallback()
    model.learn(1000, callback=record)
    eps = np.array(record.eps)
    # The callback of step k sees epsilon after k - 1 steps (it is updated after callbacks).
    np.testing.assert_allclose(eps[1:], 0.9 - 0.8 * np.arange(1, 1000) / 1000, atol=1e-6)
    after_warmup = slice(model.learning_starts, None)
    non_greedy = 1.0 - np.mean(record.taken_greedy[after_warmup])
    # A random joint action is greedy by chance with probability 1 / prod(nvec).
    expected = np.mean(eps[after_warmup]) * (1 - 1 / np.prod(SMALL_NVEC))
    assert non_greedy == pytest.approx(expected, abs=0.05)


def test_rejects_other_action_spaces():
    class AnyActionEnv(IdentityMultiDiscreteEnv):
        def __init__(self, action_space):
            super().__init__()
            self.action_space = action_space

    with pytest.raises(TypeError, match=r"needs a MultiDiscrete action space, got Discrete\(4\)"):
        BranchingDQN("MlpPolicy", AnyActionEnv(spaces.Discrete(4)))
    with pytest.raises(TypeError, match=r"needs a MultiDiscrete action space, got Box\(") as err:
        BranchingDQN("MlpPolicy", AnyActionEnv(spaces.Box(-1, 1, (3,))))
    assert str(err.value).startswith("BranchingDQN needs a MultiDiscrete action space")
    with pytest.raises(TypeError, match="got MultiBinary"):
        BranchingDQN("MlpPolicy", DummyVecEnv([lambda: AnyActionEnv(spaces.MultiBinary(3))]))
    with pytest.raises(ValueError, match="1-D nvec"):
        BranchingDQN("MlpPolicy", AnyActionEnv(spaces.MultiDiscrete([[2, 3], [4, 5]])))
    with pytest.raises(TypeError, match=r"got Discrete\(2\)"):
        BranchingDQN("MlpPolicy", "CartPole-v1")


def test_rejects_invalid_options():
    with pytest.raises(ValueError, match="'max'"):
        small_model(td_target="max")
    with pytest.raises(ValueError, match="'per_factor'"):
        small_model(branch_exploration="per_factor")


def test_dueling_aggregate_by_hand():
    value = th.tensor([[1.0], [2.0]])
    # nvec (2, 3): row 0 has advantage means 2 and 3, row 1 has 0 and 1
    advantages = th.tensor([[1.0, 3.0, 0.0, 3.0, 6.0], [0.0, 0.0, 1.0, 1.0, 1.0]])
    branch_index = th.tensor([0, 0, 1, 1, 1])
    q = dueling_aggregate(value, advantages, branch_index, th.tensor([2, 3]))
    expected = th.tensor([[0.0, 2.0, -2.0, 1.0, 4.0], [2.0, 2.0, 2.0, 2.0, 2.0]])
    th.testing.assert_close(q, expected)


def test_dueling_network_with_hand_set_weights():
    obs_space = spaces.Box(-10, 10, (2,), np.float32)
    policy = BranchingDQNPolicy(
        obs_space, spaces.MultiDiscrete([2, 3]), lambda _: 1e-3, net_arch=[], dueling=True
    )
    q_net = policy.q_net
    with th.no_grad():
        # A = W x + b on x = (x0, x1); V = x0 - x1 + 0.5
        q_net.heads.weight.copy_(
            th.tensor([[1.0, 0.0], [0.0, 1.0], [2.0, 0.0], [0.0, 0.0], [-1.0, 1.0]])
        )
        q_net.heads.bias.copy_(th.tensor([0.0, 0.0, 0.0, 3.0, 0.0]))
        q_net.value_head.weight.copy_(th.tensor([[1.0, -1.0]]))
        q_net.value_head.bias.copy_(th.tensor([0.5]))
    obs = th.tensor([[1.0, 2.0]])
    # A_0 = (1, 2), mean 1.5; A_1 = (2, 3, 1), mean 2; V = -0.5
    # Q_0 = -0.5 + (-0.5, 0.5) = (-1, 0); Q_1 = -0.5 + (0, 1, -1) = (-0.5, 0.5, -1.5)
    q = q_net(obs)
    expected = th.tensor([[[-1.0, 0.0, -th.inf], [-0.5, 0.5, -1.5]]])
    th.testing.assert_close(q, expected)
    assert policy._predict(obs).tolist() == [[1, 1]]
    # Without dueling the heads are plain Q-values: Q_0 = (1, 2), Q_1 = (2, 3, 1).
    q_net.value_head = None
    th.testing.assert_close(q_net(obs), th.tensor([[[1.0, 2.0, -th.inf], [2.0, 3.0, 1.0]]]))


def reference_loss(model: BranchingDQN, obs, action, reward, next_obs, done) -> float:
    """The BDQ loss with an explicit loop over branches, for one transition."""
    nvec = model.action_space.nvec
    edges = np.concatenate([[0], np.cumsum(nvec)])
    with th.no_grad():
        q = model.q_net.q_values_flat(th.as_tensor(obs[None]))[0]
        q_next = model.q_net.q_values_flat(th.as_tensor(next_obs[None]))[0]
        q_next_target = model.q_net_target.q_values_flat(th.as_tensor(next_obs[None]))[0]
    current, bootstrap = [], []
    for d in range(len(nvec)):
        branch = slice(edges[d], edges[d + 1])
        best = int(q_next[branch].argmax())
        bootstrap.append(float(q_next_target[branch][best]))
        current.append(float(q[branch][action[d]]))
    if model.td_target == "mean":
        targets = [reward + model.gamma * (1 - done) * np.mean(bootstrap)] * len(nvec)
    else:
        targets = [reward + model.gamma * (1 - done) * b for b in bootstrap]
    return float(F.smooth_l1_loss(th.tensor(current), th.tensor(targets, dtype=th.float32)))


@pytest.mark.parametrize("td_target", ["mean", "independent"])
def test_td_target_against_loop(td_target):
    env = IdentityMultiDiscreteEnv((3, 4, 2))
    model = small_model(env, td_target=td_target, gamma=0.9, learning_rate=0.0)
    with th.no_grad():
        # Target net differs from the online net, so double-Q and plain max disagree. Kept
        # small so TD errors stay in Huber's quadratic part, where the two targets differ.
        for param in model.q_net_target.parameters():
            param.add_(th.randn_like(param) * 0.1)
    model.set_logger(Logger(folder=None, output_formats=[]))
    obs, next_obs = fixed_obs(2)
    action, reward = np.array([2, 1, 0]), 0.25
    # One transition in the buffer, so every sample of the batch is that transition.
    model.replay_buffer.add(
        obs[None], next_obs[None], action[None], np.array([reward]), np.array([0.0]), [{}]
    )
    expected = reference_loss(model, obs, action, reward, next_obs, 0.0)
    model.train(gradient_steps=1, batch_size=8)
    assert model.logger.name_to_value["train/loss"] == pytest.approx(expected, rel=1e-5)
    # The comparison has to tell the two targets apart.
    model.td_target = "independent" if td_target == "mean" else "mean"
    other = reference_loss(model, obs, action, reward, next_obs, 0.0)
    assert abs(other - expected) > 1e-3 * expected


def test_learns_identity_task():
    env = IdentityMultiDiscreteEnv(LEARN_NVEC)
    # Tuned for speed on this one-step task (seeds 0-4 all reach >= 97.5 %): a wide single
    # layer suits one-hot inputs, and fewer updates per step beat more on these noisy rewards.
    model = BranchingDQN(
        "MlpPolicy",
        env,
        learning_rate=1e-3,
        gamma=0.0,
        learning_starts=200,
        buffer_size=5_000,
        exploration_initial_eps=1.0,
        exploration_fraction=0.5,
        exploration_final_eps=0.05,
        train_freq=4,
        target_update_interval=100,
        policy_kwargs=dict(net_arch=[256]),
        seed=0,
        device="cpu",
    )
    rng = np.random.default_rng(7)
    targets = env.sample_targets(2000, rng)
    obs = env.observe(targets)
    random_actions = env.sample_targets(2000, rng)
    chance = np.mean(1.0 / np.asarray(LEARN_NVEC))
    assert (random_actions == targets).mean() == pytest.approx(chance, abs=0.02)
    model.learn(4000)
    actions, _ = model.predict(obs, deterministic=True)
    accuracy = (actions == targets).mean()
    assert accuracy >= 0.95, accuracy


def test_save_load(tmp_path):
    model = small_model(policy_kwargs={"dueling": True}, td_target="independent")
    model.learn(200)
    obs = fixed_obs()
    before, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "bdqn.zip")

    env = IdentityMultiDiscreteEnv(ep_length=5)
    loaded = BranchingDQN.load(tmp_path / "bdqn.zip", env=env, device="cpu")
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    assert loaded.td_target == "independent" and loaded.q_net.value_head is not None
    for p, q in zip(model.policy.parameters(), loaded.policy.parameters(), strict=True):
        th.testing.assert_close(p, q)
    n_updates = loaded._n_updates
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded._n_updates > n_updates
    no_env = BranchingDQN.load(tmp_path / "bdqn.zip", device="cpu")
    np.testing.assert_array_equal(no_env.predict(obs, deterministic=True)[0], before)


@pytest.mark.parametrize("head", ["branching", "sequential", "critic"])
def test_load_in_fresh_process(tmp_path, head, fresh_process):
    model = small_model(policy_kwargs={"head": head})
    model.learn(200)
    obs = fixed_obs()
    np.save(tmp_path / "obs.npy", obs)
    model.save(tmp_path / "bdqn.zip")
    expected, _ = model.predict(obs, deterministic=True)

    code = textwrap.dedent(
        f"""
        import json, sys
        import gymnasium as gym
        import numpy as np
        from gymnasium import spaces
        import stable_baselines3
        from sb3_toss.bdqn import BranchingDQN

        class Env(gym.Env):
            observation_space = spaces.Box(0.0, 1.0, ({sum(SMALL_NVEC)},), np.float32)
            action_space = spaces.MultiDiscrete({list(SMALL_NVEC)})

            def reset(self, *, seed=None, options=None):
                super().reset(seed=seed)
                return self.observation_space.sample(), {{}}

            def step(self, action):
                return self.observation_space.sample(), 0.0, True, False, {{}}

        path = {str(tmp_path / "bdqn.zip")!r}
        obs = np.load({str(tmp_path / "obs.npy")!r})
        model = BranchingDQN.load(path, env=Env(), device="cpu")
        actions, _ = model.predict(obs, deterministic=True)
        model.learn(60, reset_num_timesteps=False)
        assert "tests" not in sys.modules and "test_bdqn" not in sys.modules
        print(json.dumps({{"actions": actions.tolist(), "dtype": str(actions.dtype)}}))
        """
    )
    out = fresh_process(code)
    assert out["dtype"] == "int64"
    np.testing.assert_array_equal(np.array(out["actions"]), expected)


def test_dummy_vec_env():
    vec_env = make_vec_env(lambda: IdentityMultiDiscreteEnv(ep_length=5), n_envs=2, seed=0)
    model = small_model(vec_env)
    model.learn(300)
    assert model.num_timesteps == 300
    obs = vec_env.reset()
    actions, _ = model.predict(obs, deterministic=False)
    assert actions.shape == (2, len(SMALL_NVEC))
    assert_valid_actions(actions, model.action_space)
    vec_env.step(actions)


def identity_envs_in_subprocesses() -> SubprocVecEnv:
    """Two identity envs in subprocesses."""
    # fork: the child needs the env class from this test module, which a fresh
    # (forkserver/spawn) interpreter could not import.
    return make_vec_env(
        IdentityMultiDiscreteEnv,
        n_envs=2,
        seed=0,
        env_kwargs=dict(ep_length=5),
        vec_env_cls=SubprocVecEnv,
        vec_env_kwargs=dict(start_method="fork"),
    )


def test_subproc_vec_env():
    vec_env = identity_envs_in_subprocesses()
    try:
        model = small_model(vec_env)
        model.learn(200)
        actions, _ = model.predict(vec_env.reset(), deterministic=True)
        assert actions.shape == (2, len(SMALL_NVEC))
        rewards, lengths = evaluate_policy(
            model, vec_env, n_eval_episodes=4, return_episode_rewards=True
        )
        # Four whole episodes of 5 steps; a step pays the share of factors matched, so an
        # episode's return is a whole number of 1 / len(SMALL_NVEC).
        assert lengths == [5, 5, 5, 5]
        k = len(SMALL_NVEC)
        assert all(abs(k * r - round(k * r)) < 1e-4 for r in rewards), rewards  # Monitor rounds
    finally:
        vec_env.close()


def train_and_record(seed: int) -> tuple[RecordCallback, dict[str, th.Tensor]]:
    model = small_model(seed=seed, policy_kwargs={"dueling": True})
    record = RecordCallback()
    model.learn(300, callback=record)
    return record, {k: v.clone() for k, v in model.policy.state_dict().items()}


def test_determinism():
    first, params_first = train_and_record(0)
    second, params_second = train_and_record(0)
    other, params_other = train_and_record(1)
    assert len(first.losses) > 100
    assert first.losses == second.losses
    np.testing.assert_array_equal(np.array(first.actions), np.array(second.actions))
    for key, value in params_first.items():
        th.testing.assert_close(value, params_second[key], rtol=0, atol=0)
    # The check above has to be able to fail: another seed gives other losses.
    assert first.losses != other.losses
    assert not th.equal(params_first["q_net.heads.weight"], params_other["q_net.heads.weight"])


def test_callbacks_and_evaluate_policy(tmp_path):
    model = small_model()
    eval_env = Monitor(IdentityMultiDiscreteEnv(ep_length=5))
    eval_callback = EvalCallback(
        eval_env, n_eval_episodes=3, eval_freq=100, log_path=str(tmp_path / "eval"), verbose=0
    )
    checkpoint = CheckpointCallback(
        save_freq=100, save_path=str(tmp_path / "ckpt"), name_prefix="m"
    )
    model.learn(300, callback=[eval_callback, checkpoint])
    assert eval_callback.n_calls == 300
    evaluations = np.load(tmp_path / "eval" / "evaluations.npz")
    assert evaluations["results"].shape == (3, 3)
    saved = sorted(p.name for p in (tmp_path / "ckpt").iterdir())
    assert saved == ["m_100_steps.zip", "m_200_steps.zip", "m_300_steps.zip"]
    restored = BranchingDQN.load(tmp_path / "ckpt" / "m_300_steps.zip", device="cpu")
    obs = fixed_obs()
    np.testing.assert_array_equal(
        restored.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )
    # evaluate_policy drives the model exactly as a hand-written greedy rollout does.
    eval_env.reset(seed=7)
    rewards, _ = evaluate_policy(model, eval_env, n_eval_episodes=5, return_episode_rewards=True)
    eval_env.reset(seed=7)
    obs, _ = eval_env.reset()  # evaluate_policy's VecEnv resets once more before it starts
    by_hand = []
    for _ in range(5):
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = eval_env.step(action)
            total += reward
            done = terminated or truncated
        by_hand.append(total)
        obs, _ = eval_env.reset()
    assert rewards == pytest.approx(by_hand, abs=1e-5)  # Monitor rounds to 6 digits


# --------------------------------------------------------------------------- sequential heads


class CoupledEnv(gym.Env):
    """One-step task whose factors only pay together: reward 1 when ``(a0 + a1) % n``
    equals the observed target, else 0.5 for the "safe" ``a0 == 0``, else 0.

    Under exploration each factor's average reward favours the safe bin and tells nothing
    about the coupled one, the trap an independent (branching) head falls into.
    """

    def __init__(self, n: int = 8) -> None:
        self.n = n
        self.observation_space = spaces.Box(0.0, 1.0, (n,), np.float32)
        self.action_space = spaces.MultiDiscrete([n, n])
        self.target = 0

    def _obs(self) -> np.ndarray:
        obs = np.zeros(self.n, np.float32)
        obs[self.target] = 1.0
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.target = int(self.np_random.integers(self.n))
        return self._obs(), {}

    def step(self, action):
        if (int(action[0]) + int(action[1])) % self.n == self.target:
            reward = 1.0
        else:
            reward = 0.5 if int(action[0]) == 0 else 0.0
        self.target = int(self.np_random.integers(self.n))
        return self._obs(), reward, True, False, {}


def _coupled_success(head: str) -> float:
    env = CoupledEnv()
    model = BranchingDQN(
        "MlpPolicy", env, seed=0, device="cpu", policy_kwargs={"head": head, "net_arch": [64, 64]}
    )
    model.learn(2000)
    test_env, hits = CoupledEnv(), 0
    for i in range(200):
        obs, _ = test_env.reset(seed=10_000 + i)
        action, _ = model.predict(obs, deterministic=True)
        hits += test_env.step(action)[1] == 1.0
    return hits / 200


def test_sequential_heads_learn_coupled_factors_that_branching_heads_miss():
    # Paper defaults (epsilon 0.95 -> 0.05 over 2,000 steps). Measured at seed 0:
    # sequential 100%, branching 11%.
    assert _coupled_success("sequential") >= 0.9
    assert _coupled_success("branching") < 0.5


def test_critic_learns_coupled_factors():
    # Measured at seed 0: 100%.
    assert _coupled_success("critic") >= 0.9


def _trained_critic(steps: int, **kwargs):
    """A small critic after ``steps`` tosses, fixed observations and its greedy actions."""
    model = small_model(policy_kwargs={"head": "critic", **kwargs})
    model.learn(steps)
    obs = th.as_tensor(fixed_obs())
    with th.no_grad():
        return model.q_net, obs, model.q_net.critic_greedy(obs)


def test_critic_greedy_is_a_coordinate_maximum_of_its_values():
    q_net, obs, greedy = _trained_critic(300, candidates=8, sweeps=3)
    with th.no_grad():
        values = q_net.q_values_flat(obs)
        # Per factor, the greedy bin is the best of that factor's bins, the others held.
        np.testing.assert_array_equal(q_net.greedy_indices(values).numpy(), greedy.numpy())
        best = q_net.critic_values(obs, greedy)
        column = greedy + q_net.offsets
        np.testing.assert_allclose(values.gather(1, column).numpy(), best[:, None].expand(-1, 3))
        # Every sampled start is worth no more than the greedy action.
        starts = q_net.start_actions
        for row in range(len(obs)):
            q_starts = q_net.critic_values(obs[row : row + 1].expand(len(starts), -1), starts)
            assert float(q_starts.max()) <= float(best[row]) + 1e-6
    assert q_net.heads.out_features == 1
    assert q_net.torso[0].in_features == q_net.features_dim + len(SMALL_NVEC)


def test_critic_ensemble_acts_on_the_minimum():
    q_net, obs, greedy = _trained_critic(200, n_critics=3, candidates=64)
    with th.no_grad():
        each = q_net.critic_values(obs, greedy, each=True)
        assert each.shape == (len(obs), 3)
        np.testing.assert_allclose(q_net.critic_values(obs, greedy), each.min(dim=1).values)
        assert not th.allclose(each[:, 0], each[:, 1])  # separately initialised critics
    assert len(q_net.more_critics) == 2


def test_critic_anchors_come_from_the_replay_buffer_and_are_saved(tmp_path):
    model = small_model(policy_kwargs={"head": "critic", "anchors": 8}, target_update_interval=50)
    model.learn(200)
    anchors = model.q_net.anchor_actions
    assert th.equal(anchors, model.q_net_target.anchor_actions)
    size = model.replay_buffer.pos
    tried = {tuple(a) for a in model.replay_buffer.actions[:size].reshape(-1, 3).tolist()}
    assert {tuple(a) for a in anchors.tolist()} <= tried
    # The first half are best-rewarded tosses: each as good as the 4th best in the buffer.
    actions = model.replay_buffer.actions[:size].reshape(-1, 3)
    rewards = model.replay_buffer.rewards[:size].reshape(-1)
    fourth = np.sort(rewards)[-4]
    for anchor in anchors[:4].numpy():
        assert rewards[(actions == anchor).all(axis=1)].max() >= fourth
    model.save(tmp_path / "m.zip")
    loaded = BranchingDQN.load(tmp_path / "m.zip", device="cpu")
    obs = fixed_obs()
    assert th.equal(loaded.q_net.anchor_actions, anchors)
    np.testing.assert_array_equal(
        loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )


def test_critic_options_are_checked():
    with pytest.raises(ValueError, match="anchors=4"):
        small_model(policy_kwargs={"head": "branching", "anchors": 4})
    with pytest.raises(ValueError, match="candidates=0"):
        small_model(policy_kwargs={"head": "critic", "candidates": 0})
    with pytest.raises(ValueError, match="dueling aggregation needs head='branching'"):
        small_model(policy_kwargs={"head": "critic", "dueling": True})
    with pytest.raises(ValueError, match="n_critics=0"):
        small_model(policy_kwargs={"head": "critic", "n_critics": 0})
    with pytest.raises(ValueError, match="target_candidates=0"):
        small_model(policy_kwargs={"head": "critic"}, target_candidates=0)


def test_sequential_greedy_decoding_is_the_teacher_forced_argmax():
    model = small_model(policy_kwargs={"head": "sequential"})
    model.learn(150)
    q_net = model.q_net
    obs = th.as_tensor(fixed_obs())
    with th.no_grad():
        greedy = q_net.greedy_indices(q_net.q_values_flat(obs))
        forced = q_net.prefix_q_values(obs, greedy)
        np.testing.assert_allclose(forced.numpy(), q_net.q_values_flat(obs).numpy(), atol=1e-6)
        # Changing an earlier choice changes what the later heads see.
        other = greedy.clone()
        other[:, 0] = (other[:, 0] + 1) % int(q_net.nvec[0])
        moved = q_net.prefix_q_values(obs, other)
        start = int(q_net.offsets[1])
        assert not th.allclose(moved[:, start:], forced[:, start:])
    assert q_net.heads[1][0].in_features == q_net.latent_dim + int(q_net.nvec[0])
    assert sum(head[-1].out_features for head in q_net.heads) == sum(SMALL_NVEC)


def test_sequential_head_options_are_checked():
    with pytest.raises(ValueError, match="head='deep'"):
        small_model(policy_kwargs={"head": "deep"})
    with pytest.raises(ValueError, match="dueling aggregation needs head='branching'"):
        small_model(policy_kwargs={"head": "sequential", "dueling": True})
    with pytest.raises(ValueError, match="prefix_code='bins'"):
        small_model(policy_kwargs={"head": "sequential", "prefix_code": "bins"})


def test_value_prefix_code_gives_each_head_one_input_per_earlier_factor():
    model = small_model(policy_kwargs={"head": "sequential", "prefix_code": "value"})
    widths = [head[0].in_features - model.q_net.latent_dim for head in model.q_net.heads]
    assert widths == list(range(len(SMALL_NVEC)))


class WatchedTraining(BranchingDQN):
    """Records, for every round of gradient steps, whether the simulators were busy."""

    def _train(self, gradient_steps: int, batch_size: int) -> None:
        self.busy.append(self.watched.waiting)
        super()._train(gradient_steps, batch_size)


class UpdatesPerStep(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.updates: list[int] = []

    def _on_step(self) -> bool:
        self.updates.append(self.model._n_updates)
        return True


def _learn_in_subprocesses(overlap: bool) -> tuple[WatchedTraining, UpdatesPerStep]:
    vec_env = identity_envs_in_subprocesses()
    try:
        model = WatchedTraining(
            "MlpPolicy",
            vec_env,
            learning_starts=50,
            buffer_size=2_000,
            target_update_interval=100,
            gradient_steps=2,
            policy_kwargs=dict(net_arch=[32, 32]),
            train_while_stepping=overlap,
            seed=0,
            device="cpu",
        )
        model.watched, model.busy = vec_env, []
        record = UpdatesPerStep()
        model.learn(300, callback=record)
    finally:
        vec_env.close()
    return model, record


def test_train_while_stepping_runs_every_update_while_the_simulators_step():
    before, before_record = _learn_in_subprocesses(False)
    during, during_record = _learn_in_subprocesses(True)
    again, _ = _learn_in_subprocesses(True)
    # Without the option SB3's order: every round after the step. With it, every round but
    # the last (run when learn ends) while the next step is being simulated.
    assert len(before.busy) > 100 and not any(before.busy)
    assert all(during.busy[:-1]) and not during.busy[-1]
    # The same updates at the same step boundaries, so checkpoints and logs see the same count.
    assert during._n_updates == before._n_updates
    assert during_record.updates == before_record.updates
    # Each round one step later: other weights, reproducible under the seed.
    weights = {k: v.clone() for k, v in during.policy.state_dict().items()}
    assert not th.equal(
        weights["q_net.heads.weight"], before.policy.state_dict()["q_net.heads.weight"]
    )
    for key, value in again.policy.state_dict().items():
        th.testing.assert_close(value, weights[key], rtol=0, atol=0)
    # Once learn is over the env is the caller's again.
    assert during.get_env() is not None and not isinstance(during.get_env(), VecEnvWrapper)


def test_train_while_stepping_changes_nothing_with_the_simulator_in_process():
    env = IdentityMultiDiscreteEnv(ep_length=5)
    plain = small_model(env)
    plain.learn(300)
    overlapped = small_model(IdentityMultiDiscreteEnv(ep_length=5), train_while_stepping=True)
    overlapped.learn(300)
    for key, value in plain.policy.state_dict().items():
        th.testing.assert_close(value, overlapped.policy.state_dict()[key], rtol=0, atol=0)
