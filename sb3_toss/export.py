"""Export a trained BranchingDQN's greedy policy and its Q-values (TorchScript, ONNX).

The exported graph maps observations ``(batch, obs_dim)`` (float32) to the greedy action
``(batch, n_factors)`` (int64) and the 120 per-factor Q-values ``(batch, sum(nvec))``, for
every head (the critic's search included), as SB3's docs export a policy: a plain
``nn.Module`` around the policy's network, traced.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch as th
from torch import nn

from sb3_toss.errors import UsageError

FORMATS = ("torchscript", "onnx")


class GreedyPolicy(nn.Module):
    """The greedy action and the per-factor Q-values of a ``BranchingQNetwork``."""

    def __init__(self, q_net: nn.Module) -> None:
        super().__init__()
        self.q_net = q_net

    def forward(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        q_net = self.q_net
        if q_net.head == "critic":
            features = q_net.extract_features(obs, q_net.features_extractor)
            # With the observation, a crowd ranker's choice among boxes.
            best = q_net._search(features, *q_net.act_search, obs=obs)
            return best + q_net.action_start, q_net._coordinate_values(features, best)
        q = q_net.q_values_flat(obs)
        return q_net.greedy_indices(q) + q_net.action_start, q


def greedy_module(model: Any) -> GreedyPolicy:
    """The model's greedy policy as a module on the CPU, in evaluation mode."""
    model.policy.set_training_mode(False)
    return GreedyPolicy(model.q_net).to("cpu").eval()


def export(model: Any, path: str | Path, fmt: str = "torchscript") -> Path:
    """Write the greedy policy to ``path`` (``.pt`` for TorchScript, ``.onnx`` for ONNX).

    :param model: a BranchingDQN
    :param path: output file
    :param fmt: ``"torchscript"`` or ``"onnx"`` (the dynamo-based exporter: the legacy
        one got dueling models' Q-values wrong by a constant per branch; needs the
        ``export`` extra)
    """
    if fmt not in FORMATS:
        raise UsageError(f"format {fmt!r}: expected one of {', '.join(FORMATS)}")
    path = Path(path)
    module = greedy_module(model)
    example = th.zeros((8, *model.observation_space.shape), dtype=th.float32)
    with th.no_grad():
        if fmt == "torchscript":
            traced = th.jit.trace(module, example)
            path.parent.mkdir(parents=True, exist_ok=True)
            traced.save(str(path))
            return path
        try:
            import onnxscript  # noqa: F401  (the exporter's dependency)
        except ImportError:
            raise UsageError(
                'ONNX export needs the export extra: pip install -e ".[export]"'
            ) from None
        batch = th.export.Dim("batch", min=1)
        program = th.onnx.export(
            module,
            (example,),
            dynamo=True,
            input_names=["obs"],
            output_names=["actions", "q_values"],
            dynamic_shapes=({0: batch},),
            verbose=False,
        )
        path.parent.mkdir(parents=True, exist_ok=True)
        program.save(str(path))
    return path
