"""``sb3-toss export``: a trained model's greedy policy and Q-values as TorchScript or ONNX."""

from __future__ import annotations

import argparse
from pathlib import Path

from .pt_table import add_trust_option, check_output, model_loader

SUFFIX = {"torchscript": ".pt", "onnx": ".onnx"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="export a model's greedy policy and Q-values (TorchScript or ONNX)",
        description="Write a graph from observations (batch, obs_dim) to the greedy action "
        "(batch, 6) and the 120 per-factor Q-values (batch, 120).",
    )
    p.add_argument("model", help="BranchingDQN .zip")
    p.add_argument("--format", choices=tuple(SUFFIX), default="torchscript", dest="fmt")
    p.add_argument("--out", default=None, help="output file (default: the model's name, .pt/.onnx)")
    add_trust_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    suffix = SUFFIX[args.fmt]
    out = args.out or str(Path(args.model).with_suffix(suffix))
    check_output(out, "--out", (suffix,))
    from sb3_toss.export import export

    model = model_loader(args)(args.model)
    path = export(model, out, args.fmt)
    print(f"{args.fmt}: {path} (obs {tuple(model.observation_space.shape)} -> actions, q_values)")
    return 0
