"""Callbacks for sb3-toss training runs."""

from sb3_toss.callbacks.reward_curve import RewardCurveCallback, plot_reward_curve

__all__ = ["RewardCurveCallback", "plot_reward_curve"]
