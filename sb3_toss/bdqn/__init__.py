"""BranchingDQN: action-branching DQN for MultiDiscrete action spaces."""

from sb3_toss.bdqn.bdqn import BranchingDQN
from sb3_toss.bdqn.policies import (
    LANDING_FIELDS,
    BranchingDQNPolicy,
    BranchingQNetwork,
    MlpPolicy,
)

__all__ = ["LANDING_FIELDS", "BranchingDQN", "BranchingDQNPolicy", "BranchingQNetwork", "MlpPolicy"]
