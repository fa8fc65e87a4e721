"""Branching Dueling Q-Network style DQN for MultiDiscrete action spaces."""

from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.vec_env import SubprocVecEnv, VecEnv, VecEnvWrapper
from torch.nn import functional as F

from sb3_toss.bdqn.policies import (
    LOG_VAR_RANGE,
    BranchingDQNPolicy,
    BranchingQNetwork,
    MlpPolicy,
    check_multidiscrete,
    histogram_target,
    touch_targets,
)
from sb3_toss.errors import UsageError

SelfBranchingDQN = TypeVar("SelfBranchingDQN", bound="BranchingDQN")

TD_TARGETS = ("mean", "independent")
BRANCH_EXPLORATIONS = ("joint", "independent")
#: Adam's step size for a crowd ranker's touch head (``crowd={"touch": True}``), the one it
#: was measured with offline
TOUCH_LEARNING_RATE = 1e-3
_NEEDS_LANDINGS = (
    "a landing critic needs a replay buffer whose samples carry the landings "
    "(replay_buffer_class=sb3_toss.envs.landing.LandingReplayBuffer)"
)


class BranchingDQN(DQN):
    """
    Branching Deep Q-Network for ``MultiDiscrete`` action spaces.

    One Q-value head per action factor on a shared torso, so the network has ``sum(nvec)``
    outputs instead of ``prod(nvec)``. Action branching: Tavakoli, Pardo and Kormushev,
    "Action Branching Architectures for Deep Reinforcement Learning", AAAI 2018,
    https://arxiv.org/abs/1711.08946. Default hyperparameters follow Kiyokawa et al.,
    "Task-Difficulty-Aware Efficient Object Arrangement Leveraging Tossing Motions",
    where this is the Tossing Motion Generator.

    From Kiyokawa et al.: ``learning_rate=1e-3``, ``batch_size=64``, ``gamma=0.8``, a
    ``[256, 256]`` torso (the policy default), ``exploration_initial_eps=0.95``,
    ``exploration_final_eps=0.05`` and ``exploration_fraction=1.0`` (epsilon decays linearly over
    the whole run). The others (``buffer_size``, ``learning_starts``, ``train_freq``,
    ``gradient_steps``, ``target_update_interval``, ``tau``, ``max_grad_norm``) are our choices
    for a run of about 30,000 steps. From BDQ: the mean-over-branches double-Q TD target and,
    with ``policy_kwargs={"dueling": True}``, the dueling aggregation
    ``Q_d = V + A_d - mean(A_d)``.

    :param policy: The policy model to use (``"MlpPolicy"`` or a policy class)
    :param env: The environment to learn from (if registered in Gym, can be str).
        Its action space must be ``MultiDiscrete`` with a 1-D ``nvec``.
    :param learning_rate: The learning rate, it can be a function
        of the current progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before
        learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: the soft update coefficient ("Polyak update", between 0 and 1),
        default 1 for hard update
    :param gamma: the discount factor
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple
        of frequency and unit like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout
        (see ``train_freq``). Set to ``-1`` means to do as many gradient steps as steps done in
        the environment during the rollout.
    :param replay_buffer_class: Replay buffer class to use (for instance ``HerReplayBuffer``).
        If ``None``, it will be automatically selected.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer
        at a cost of more complexity.
    :param n_steps: When ``n_steps > 1``, uses n-step returns (with the ``NStepReplayBuffer``).
        Only used when ``replay_buffer_class`` is ``None``.
    :param target_update_interval: update the target network every ``target_update_interval``
        environment steps.
    :param exploration_fraction: fraction of entire training period over which the exploration
        rate is reduced
    :param exploration_initial_eps: initial value of random action probability
    :param exploration_final_eps: final value of random action probability
    :param max_grad_norm: The maximum value for the gradient clipping
    :param td_target: ``"mean"`` (BDQ): one target shared by all branches,
        ``y = r + gamma * (1 - done) * mean_d Q'_d(s', argmax_a Q_d(s', a))``;
        ``"independent"``: one target per branch,
        ``y_d = r + gamma * (1 - done) * Q'_d(s', argmax_a Q_d(s', a))``.
        Both use double Q-learning (online net picks, target net evaluates); the Huber loss is
        averaged over branches.
    :param branch_exploration: ``"joint"``: with probability epsilon the whole action is
        random (eq. 1 of Kiyokawa et al.); ``"independent"``: every branch is replaced by a
        random sub-action with probability epsilon on its own.
    :param local_noise: Standard deviation, in bins, of a rounded Gaussian step added to every
        factor the exploration leaves greedy (0: none). Gathers data near the greedy action,
        where a precise policy needs its values right, while epsilon covers the rest.
    :param target_candidates: With ``policy_kwargs={"head": "critic"}``: how many sampled
        starts the greedy search of the TD target's next action tries (fewer than the
        policy's, as it runs on every minibatch)
    :param target_sweeps: Rounds of coordinate ascent of that search
    :param crowd_training: With ``policy_kwargs={"crowd": {...}}``: learn the crowd ranker
        alone. Exploring actions are drawn uniformly from the landing critic's ``k`` best
        (epsilon is not used), and each gradient step fits the ranker to whether those
        tosses landed in the slot (cross-entropy); the critic is left as it is
    :param train_while_stepping: With simulators in subprocesses (``SubprocVecEnv``): run
        each step's gradient steps while the simulators compute the next step, instead of
        after it. The updates are the same, one step later: the next action is chosen before
        them and their minibatches do not hold the step being simulated
    :param stats_window_size: Window size for the rollout logging, specifying the number of
        episodes to average the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation,
        e.g. ``{"net_arch": [256, 256], "dueling": True}``
    :param verbose: Verbosity level: 0 for no output, 1 for info messages (such as device or
        wrappers used), 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
        Setting it to auto, the code will be run on the GPU if possible.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    q_net: BranchingQNetwork
    q_net_target: BranchingQNetwork
    policy: BranchingDQNPolicy
    action_space: spaces.MultiDiscrete

    def __init__(
        self,
        policy: str | type[BranchingDQNPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 100_000,
        learning_starts: int = 100,
        batch_size: int = 64,
        tau: float = 1.0,
        gamma: float = 0.8,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        target_update_interval: int = 500,
        exploration_fraction: float = 1.0,
        exploration_initial_eps: float = 0.95,
        exploration_final_eps: float = 0.05,
        max_grad_norm: float = 10,
        td_target: str = "mean",
        branch_exploration: str = "joint",
        local_noise: float = 0.0,
        target_candidates: int = 32,
        target_sweeps: int = 1,
        crowd_training: bool = False,
        train_while_stepping: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if td_target not in TD_TARGETS:
            raise UsageError(f"td_target must be one of {TD_TARGETS}, got {td_target!r}")
        if branch_exploration not in BRANCH_EXPLORATIONS:
            raise UsageError(
                f"branch_exploration must be one of {BRANCH_EXPLORATIONS}, "
                f"got {branch_exploration!r}"
            )
        # SB3 would only fail an assert listing space classes; check first for a clear message.
        if env is not None:
            env = maybe_make_env(env, verbose)
            check_multidiscrete(env.action_space, type(self).__name__)

        # DQN.__init__ hard-codes supported_action_spaces=(spaces.Discrete,), so it is skipped
        # and its attribute set-up repeated below; everything else is inherited from DQN.
        OffPolicyAlgorithm.__init__(
            self,
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=None,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=(spaces.MultiDiscrete,),
            support_multi_env=True,
        )

        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_fraction = exploration_fraction
        self.target_update_interval = target_update_interval
        # Counts env.step() calls, for target updates with several envs
        self._n_calls = 0
        self.max_grad_norm = max_grad_norm
        self.exploration_rate = 0.0
        self.td_target = td_target
        self.branch_exploration = branch_exploration
        if not float(local_noise) >= 0.0:
            raise UsageError(f"local_noise={local_noise} must be at least 0")
        self.local_noise = float(local_noise)
        if int(target_candidates) < 1 or int(target_sweeps) < 0:
            raise UsageError(
                f"target_candidates={target_candidates}, target_sweeps={target_sweeps}: "
                "need target_candidates >= 1, target_sweeps >= 0"
            )
        self.target_candidates = int(target_candidates)
        self.target_sweeps = int(target_sweeps)
        self.crowd_training = bool(crowd_training)
        self.train_while_stepping = bool(train_while_stepping)
        # Gradient steps waiting for the simulators' next step (train_while_stepping)
        self._pending: list[tuple[int, int]] | None = None

        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        # A model made on Toss-v0 keeps the env's action grid (saved with it, plain JSON),
        # so that it is refused where the bins would mean other angles.
        if self.env is not None and self.env.has_attr("action_grid"):
            self.toss_grid = self.env.get_attr("action_grid", [0])[0]
        # Up front rather than at the first gradient step, hundreds of tosses in.
        if self.q_net.landing is not None and not hasattr(self.replay_buffer, "landings"):
            raise UsageError(_NEEDS_LANDINGS)
        if self.crowd_training and self.q_net.crowd is None:
            raise UsageError(
                'crowd_training=True needs a crowd ranker: policy_kwargs={"crowd": {}}'
            )
        # The touch head has its own optimizer: its loss must not move the critic, nor its
        # gradients change the critic's clipping.
        touch = getattr(self.q_net, "touch_net", None)
        self.touch_optimizer = (
            th.optim.Adam(touch.parameters(), lr=TOUCH_LEARNING_RATE) if touch is not None else None
        )

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        if getattr(self, "touch_optimizer", None) is not None:
            state_dicts = [*state_dicts, "touch_optimizer"]
        return state_dicts, variables

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_pending"]

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        if self._pending is not None:
            self._pending.append((gradient_steps, batch_size))
            return
        self._train(gradient_steps, batch_size)

    def _run_pending(self) -> None:
        """The gradient steps deferred by :meth:`train` while learning with
        ``train_while_stepping``."""
        pending, self._pending = self._pending or [], None
        # The simulators have the cores meanwhile: more threads here only contend with them
        # (one thread measured faster than two on two cores with two simulators).
        threads = th.get_num_threads()
        th.set_num_threads(1)
        try:
            for gradient_steps, batch_size in pending:
                self._train(gradient_steps, batch_size)
        finally:
            th.set_num_threads(threads)
            self._pending = []

    def _train(self, gradient_steps: int, batch_size: int) -> None:
        # Switch to train mode (this affects batch norm / dropout)
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)

        branch_loss = {
            "branching": self._branching_loss,
            "sequential": self._sequential_loss,
            "critic": self._critic_loss if self.q_net.landing is None else self._landing_loss,
        }[self.q_net.head]
        if self.crowd_training:
            branch_loss = self._crowd_loss
        # The touch head learns beside the critic from the open container's tosses.
        touch_loss = None
        if self.touch_optimizer is not None and not self.crowd_training:
            touch_loss = self._touch_loss
        # Walking the module tree for parameters() costs ~0.1 ms, so do it once per call,
        # not once per gradient step.
        parameters = list(self.policy.parameters())

        losses = []
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            loss = branch_loss(replay_data, discounts)
            losses.append(loss.detach())

            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(parameters, self.max_grad_norm)
            self.policy.optimizer.step()
            if touch_loss is not None and getattr(replay_data, "cell_hits", None) is not None:
                self.touch_optimizer.zero_grad()
                touch_loss(replay_data).backward()
                self.touch_optimizer.step()

        self._n_updates += gradient_steps
        if self.crowd_training and gradient_steps > 0:
            for net in (self.q_net, self.q_net_target):
                net.crowd_ready.fill_(True)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if losses:
            self.logger.record("train/loss", th.stack(losses).mean().item())

    def _on_step(self) -> None:
        super()._on_step()  # DQN's: the target update, epsilon
        anchors = getattr(self.q_net, "anchors", 0)
        if anchors and self._n_calls % max(self.target_update_interval // self.n_envs, 1) == 0:
            self._refresh_anchors(anchors)

    def _refresh_anchors(self, k: int) -> None:
        """The critic's anchored search starts from the replay buffer: half the best-rewarded
        tosses (the actions known to land), half drawn uniformly (where the data is)."""
        buffer = self.replay_buffer
        size = buffer.buffer_size if buffer.full else buffer.pos
        if size == 0:
            return
        actions = buffer.actions[:size].reshape(-1, self.q_net.n_branches)
        rewards = buffer.rewards[:size].reshape(-1)
        top = min(k // 2, len(rewards))
        best = np.argpartition(-rewards, top - 1)[:top] if top else np.zeros(0, np.int64)
        drawn = np.random.randint(len(rewards), size=k - top)  # noqa: NPY002 - seeded by SB3
        chosen = th.as_tensor(actions[np.concatenate([best, drawn])], dtype=th.long)
        for net in (self.q_net, self.q_net_target):
            net.anchor_actions.copy_(chosen.to(net.anchor_actions.device))

    def _branching_loss(self, data: Any, discounts: th.Tensor | float) -> th.Tensor:
        """Huber loss of branching heads, averaged over batch and branches, against the BDQ
        mean target or per-branch targets, with double Q-learning per branch."""
        q_net, q_net_target = self.q_net, self.q_net_target
        offsets = q_net.offsets
        with th.no_grad():
            # Double Q-learning per branch: the online net picks, the target net evaluates.
            next_columns = (
                q_net.greedy_indices(q_net.q_values_flat(data.next_observations)) + offsets
            )
            next_q_values = q_net_target.q_values_flat(data.next_observations).gather(
                1, next_columns
            )
            if self.td_target == "mean":
                next_q_values = next_q_values.mean(dim=1, keepdim=True)
            target_q_values = data.rewards + (1 - data.dones) * discounts * next_q_values

        # Stored actions are absolute (they include MultiDiscrete.start); columns are not.
        columns = data.actions.long() + (offsets - q_net.action_start)
        current_q_values = q_net.q_values_flat(data.observations).gather(1, columns)
        # Mean over batch and branches: each branch's Huber loss weighs the same.
        return F.smooth_l1_loss(current_q_values, target_q_values.expand_as(current_q_values))

    def _sequential_loss(self, data: Any, discounts: th.Tensor | float) -> th.Tensor:
        """Huber loss of sequential heads (Metz et al. 2017): head ``d`` at the stored
        prefix learns the best value head ``d + 1`` sees after it; the last head learns the
        TD target, with double Q-learning on the greedy decoding of the next state."""
        q_net, q_net_target = self.q_net, self.q_net_target
        offsets, nvec = q_net.offsets, q_net.nvec
        indices = data.actions.long() - q_net.action_start
        n = q_net.n_branches
        with th.no_grad():
            next_indices = q_net.greedy_indices(q_net.q_values_flat(data.next_observations))
            next_q = q_net_target.prefix_q_values(data.next_observations, next_indices)
            last = next_q.gather(1, next_indices[:, -1:] + offsets[-1])
            target_last = data.rewards + (1 - data.dones) * discounts * last
        here = q_net.prefix_q_values(data.observations, indices)
        with th.no_grad():
            # Within the action, the online net's own next head is the target: a target
            # network here would delay what the last head learns by n - 1 of its updates.
            inner = [
                here[:, int(offsets[d + 1]) : int(offsets[d + 1] + nvec[d + 1])].max(dim=1).values
                for d in range(n - 1)
            ]
            targets = th.cat([th.stack(inner, dim=1), target_last], dim=1) if inner else target_last
        return F.smooth_l1_loss(here.gather(1, indices + offsets), targets)

    def _critic_loss(self, data: Any, discounts: th.Tensor | float) -> th.Tensor:
        """Huber loss of the action-in critic against the double-Q TD target: the online
        critic's greedy search (from ``target_candidates`` starts) picks the next action,
        the target critic evaluates it."""
        q_net = self.q_net
        with th.no_grad():
            next_q = 0.0
            # The float check first: at gamma 0 no tensor is read back (no sync per update).
            if (not isinstance(discounts, float) or discounts > 0) and th.any(data.dones < 1):
                next_actions = q_net.critic_greedy(
                    data.next_observations, self.target_candidates, self.target_sweeps
                )
                next_q = self.q_net_target.critic_values(data.next_observations, next_actions)
                next_q = next_q.unsqueeze(1)
            target_q_values = data.rewards + (1 - data.dones) * discounts * next_q
        indices = data.actions.long() - q_net.action_start
        # Every critic learns the same target on its own; their minimum is what acts.
        current = q_net.critic_values(data.observations, indices, each=True)
        return F.smooth_l1_loss(current, target_q_values.expand_as(current))

    def _landing_loss(self, data: Any, discounts: th.Tensor | float) -> th.Tensor:
        """Negative log-likelihood of the tosses' landings under a landing critic: release and
        staying on the shelf (cross-entropy), the rest position along and across the plane
        (Gaussian or histogram, for boxes that stayed on the shelf) and resting upright in the
        slot (for boxes that came to rest within the window of its centre), summed over an
        ensemble's members. No TD target: a toss's landing is all its value depends on."""
        landings = getattr(data, "landings", None)
        if landings is None:  # a buffer swapped in after set-up (load_replay_buffer)
            raise UsageError(_NEEDS_LANDINGS)
        q_net = self.q_net
        indices = data.actions.long() - q_net.action_start
        # An ensemble's members each learn the same landings: the sum of their losses, taken
        # over the stacked outputs at once (fewer, larger ops: a cheaper backward pass).
        outs, prior = q_net.all_landing_outputs(data.observations, indices)
        return self._member_landing_loss(th.stack(outs), prior, landings)

    def _crowd_loss(self, data: Any, discounts: th.Tensor | float) -> th.Tensor:
        """Cross-entropy of the crowd ranker against whether each toss landed in its slot.
        Only the ranker's weights get gradients: the critic is not part of this loss."""
        landings = getattr(data, "landings", None)
        if landings is None:
            raise UsageError(_NEEDS_LANDINGS)
        indices = (data.actions.long() - self.q_net.action_start).unsqueeze(1)
        logits = self.q_net.crowd_logits(data.observations, indices).squeeze(1)
        return F.binary_cross_entropy_with_logits(logits, landings[:, -1])

    def _touch_loss(self, data: Any) -> th.Tensor:
        """Cross-entropy of the touch head against whether each toss's path reached into a
        box standing in each of the eight cells (:func:`~sb3_toss.bdqn.policies.touch_targets`), over the cells inside
        the grid."""
        indices = (data.actions.long() - self.q_net.action_start).unsqueeze(1)
        logits = self.q_net.touch_logits(data.observations, indices).squeeze(1)
        reached, inside = touch_targets(data.cell_hits)
        target, weight = reached.to(logits.dtype), inside.to(logits.dtype)
        return F.binary_cross_entropy_with_logits(
            logits, target, weight=weight, reduction="sum"
        ) / weight.sum().clamp(min=1.0)

    def _member_landing_loss(
        self, out: th.Tensor, prior: th.Tensor, landings: th.Tensor
    ) -> th.Tensor:
        """The negative log-likelihood of the minibatch's landings under one landing critic's
        outputs ``out`` (batch, n), or the sum of several critics' own under their stacked
        outputs (members, batch, n)."""
        q_net = self.q_net
        members = out.shape[0] if out.dim() == 3 else 1
        shape = out.shape[:-1]
        released, on_shelf, landing_s, dx, dy, in_slot = landings.unbind(dim=1)
        wx, wy = q_net.landing_window
        near = on_shelf * (dx.abs() < wx) * (dy.abs() < wy)

        def bce(logits: th.Tensor, target: th.Tensor, weight: th.Tensor | None = None):
            # The mean over the minibatch, summed over the members.
            weight = None if weight is None else weight.expand(shape)
            return members * F.binary_cross_entropy_with_logits(
                logits, target.expand(shape), weight=weight
            )

        loss = bce(out[..., 0], released) + bce(out[..., 1], on_shelf, released)
        shelf = on_shelf.sum().clamp(min=1.0)
        if q_net.landing_bin is not None:
            # Cross-entropy against each rest position smoothed over 0.75 bins (HL-Gauss).
            sigma = 0.75 * q_net.landing_bin
            along, across = q_net.histogram_logits(out)
            for logits, edges, x in (
                (along, q_net.along_edges, landing_s - prior),
                (across, q_net.across_edges, dy),
            ):
                target = histogram_target(x, edges, sigma)
                nll = -(target * F.log_softmax(logits, dim=-1)).sum(dim=-1)
                loss = loss + (nll * on_shelf).sum() / shelf
        else:
            for k, error in ((2, landing_s - prior), (4, dy)):
                log_var = out[..., k + 1].clamp(*LOG_VAR_RANGE)
                nll = 0.5 * (log_var + (error - out[..., k]) ** 2 / log_var.exp())
                loss = loss + (nll * on_shelf).sum() / shelf
        # Upright in the slot is learned from the boxes that came to rest near its centre
        # only, weighted as a full minibatch of them.
        loss = loss + bce(out[..., -1], in_slot, near) * len(near) / near.sum().clamp(min=1.0)
        return loss

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        Get the greedy per-branch action, with epsilon-greedy exploration when not deterministic.

        :param observation: the input observation, single or vectorized
        :param state: The last states (can be None, used in recurrent policies)
        :param episode_start: The last masks (can be None, used in recurrent policies)
        :param deterministic: Whether or not to return deterministic actions.
        :return: the model's action, of shape ``(n_factors,)`` or ``(n_envs, n_factors)``, and
            the next state (used in recurrent policies)
        """
        if self.crowd_training and not deterministic:
            return self._crowd_explore(observation), state
        action, state = self.policy.predict(observation, state, episode_start, deterministic)
        action = action.astype(np.int64, copy=False)
        if deterministic or (self.exploration_rate <= 0.0 and self.local_noise <= 0.0):
            return action, state

        n_factors = len(self.action_space.nvec)
        greedy = action.reshape(-1, n_factors)
        n_batch = greedy.shape[0]
        rng = self.action_space.np_random
        nvec = self.action_space.nvec
        if self.local_noise > 0.0:
            step = np.rint(rng.normal(0.0, self.local_noise, greedy.shape)).astype(np.int64)
            low = self.action_space.start
            greedy = np.clip(greedy + step, low, low + nvec - 1)
            action = greedy.reshape(action.shape)
        # Unlike SB3's DQN, which draws once per call, every env decides on its own, so the
        # exploration rate per env does not depend on the number of envs. The action space's
        # generator is the one SB3 seeds in set_random_seed(), so runs stay reproducible.
        if self.branch_exploration == "joint":
            explore = rng.random((n_batch, 1)) < self.exploration_rate
        else:
            explore = rng.random((n_batch, n_factors)) < self.exploration_rate
        if not explore.any():
            return action, state
        random_action = self.action_space.start + rng.integers(nvec, size=(n_batch, n_factors))
        mixed = np.where(explore, random_action, greedy).astype(np.int64, copy=False)
        return mixed.reshape(action.shape), state

    def _crowd_explore(self, observation: np.ndarray) -> np.ndarray:
        """One of the landing critic's ``k`` best actions per observation, drawn uniformly."""
        obs, vectorized = self.policy.obs_to_tensor(observation)
        with th.no_grad():
            bins = self.q_net.crowd_sample(obs) + self.q_net.action_start
        action = bins.cpu().numpy().astype(np.int64)
        return action if vectorized else action[0]

    def learn(
        self: SelfBranchingDQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "BranchingDQN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfBranchingDQN:
        env = self.env
        overlap = self.train_while_stepping and env is not None and _in_subprocesses(env)
        if overlap:
            self.env, self._pending = _TrainWhileStepping(env, self._run_pending), []
        try:
            super().learn(
                total_timesteps=total_timesteps,
                callback=callback,
                log_interval=log_interval,
                tb_log_name=tb_log_name,
                reset_num_timesteps=reset_num_timesteps,
                progress_bar=progress_bar,
            )
            if overlap:
                # The last step's updates, which no further step would run
                self._run_pending()
        finally:
            if overlap:
                self.env, self._pending = env, None
        return self


def _in_subprocesses(env: VecEnv) -> bool:
    """Whether the innermost of ``env``'s vec-env wrappers steps in subprocesses."""
    while isinstance(env, VecEnvWrapper):
        env = env.venv
    return isinstance(env, SubprocVecEnv)


class _TrainWhileStepping(VecEnvWrapper):
    """Runs the learner's waiting gradient steps between sending the actions to the
    simulators and collecting what they did."""

    def __init__(self, venv: VecEnv, run_pending: Any) -> None:
        super().__init__(venv)
        self._run_pending = run_pending

    def reset(self):
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        self.venv.step_async(actions)
        self._run_pending()

    def step_wait(self):
        return self.venv.step_wait()
