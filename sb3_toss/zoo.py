"""rl-baselines3-zoo with ``BranchingDQN``: the zoo's own scripts, with ``bdqn`` registered.

Usage::

    python -m sb3_toss.zoo train --algo bdqn --env sb3_toss/Toss-v0 [zoo options]
    python -m sb3_toss.zoo enjoy --algo bdqn --env sb3_toss/Toss-v0 -f logs --load-best
    python -m sb3_toss.zoo record_video --algo bdqn --env sb3_toss/Toss-v0 -f logs -n 300

The zoo's algorithm table is a plain dict: adding ``bdqn`` (and its hyperparameter sampler
for ``-optimize``) before its script runs is all it needs. ``train`` reads the paper's
settings from ``sb3_toss/hyperparams/bdqn.yml`` unless ``--conf-file`` is given. Needs the
``zoo`` extra (``pip install -e ".[zoo]"``).
"""

from __future__ import annotations

import runpy
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ALGO = "bdqn"
HYPERPARAMS = Path(__file__).with_name("hyperparams") / f"{ALGO}.yml"
SCRIPTS = ("train", "enjoy", "record_video")


def sample_bdqn_params(
    trial: Any, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """The zoo's ``-optimize`` search space for BranchingDQN on the toss."""
    head = trial.suggest_categorical("head", ["critic", "branching"])
    net_arch = trial.suggest_categorical("net_arch", ["small", "medium"])
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "batch_size": 2 ** trial.suggest_int("batch_size_pow", 5, 8),
        "gamma": trial.suggest_categorical("gamma", [0.0, 0.8, 0.95]),
        "exploration_fraction": trial.suggest_float("exploration_fraction", 0.1, 1.0),
        "exploration_final_eps": trial.suggest_float("exploration_final_eps", 0.0, 0.1),
        "target_update_interval": trial.suggest_int("target_update_interval", 100, 2000, log=True),
        "policy_kwargs": {
            "net_arch": {"small": [64, 64], "medium": [256, 256]}[net_arch],
            "head": head,
        },
    }


def _convert(params: dict[str, Any]) -> dict[str, Any]:
    """A study's best trial (its raw parameters) as model settings, for ``--trained-agent``
    style reuse of ``-optimize`` results."""
    from optuna.trial import FixedTrial

    return sample_bdqn_params(FixedTrial(params), 0, 1, {})


def register() -> None:
    """Add ``bdqn`` to the zoo's tables and ``sb3_toss/Toss-v0`` to Gymnasium's."""
    try:
        from rl_zoo3 import hyperparams_opt, utils
    except ImportError:
        raise SystemExit('sb3_toss.zoo needs rl-baselines3-zoo: pip install -e ".[zoo]"') from None
    import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
    from sb3_toss.bdqn import BranchingDQN

    utils.ALGOS[ALGO] = BranchingDQN
    hyperparams_opt.HYPERPARAMS_SAMPLER[ALGO] = sample_bdqn_params
    hyperparams_opt.HYPERPARAMS_CONVERTER[ALGO] = _convert


def main(argv: Sequence[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in SCRIPTS:
        raise SystemExit(f"usage: python -m sb3_toss.zoo {{{','.join(SCRIPTS)}}} [zoo options]")
    script, rest = argv[0], argv[1:]
    register()
    if script == "train" and not {"-conf", "--conf-file"} & set(rest):
        rest += ["--conf-file", str(HYPERPARAMS)]
    sys.argv = [f"rl_zoo3/{script}.py", *rest]
    runpy.run_module(f"rl_zoo3.{script}", run_name="__main__")


if __name__ == "__main__":
    main()
