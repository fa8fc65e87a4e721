"""BranchingDQN: action-branching DQN for MultiDiscrete action spaces."""

from sb3_toss.bdqn.bdqn import BranchingDQN
from sb3_toss.bdqn.policies import BranchingDQNPolicy, BranchingQNetwork, MlpPolicy

__all__ = ["BranchingDQN", "BranchingDQNPolicy", "BranchingQNetwork", "MlpPolicy"]
