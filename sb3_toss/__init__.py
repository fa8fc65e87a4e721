"""sb3-toss: learn when to toss a box into its slot and when to place it, and how to toss."""

import gymnasium as gym

__version__ = "0.1.0"

# One registration loop, panda-gym style: ``gym.make("sb3_toss/Toss-v0")`` works after
# ``import sb3_toss``. The entry point is a string so that pybullet loads only on make().
# No max_episode_steps: the env truncates at its own ``episode_length`` (one limit only).
for _env_id, _entry_point in (("sb3_toss/Toss-v0", "sb3_toss.envs.toss_env:TossEnv"),):
    if _env_id not in gym.registry:
        gym.register(id=_env_id, entry_point=_entry_point)

__all__ = ["BranchingDQN", "__version__"]


def __getattr__(name: str):
    # Lazy, so that ``import sb3_toss`` (and every CLI call) does not pay for torch.
    if name == "BranchingDQN":
        from sb3_toss.bdqn import BranchingDQN

        return BranchingDQN
    raise AttributeError(f"module 'sb3_toss' has no attribute {name!r}")
