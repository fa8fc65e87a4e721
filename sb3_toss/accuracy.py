"""Toss accuracy per slot: greedy tosses at every slot with no neighbouring boxes."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

#: A released box that rolled by more than this (degrees, about the axis across the swing
#: plane, from release to rest) tumbled: end over end rather than dropped onto its base
TUMBLE_DEG = 60.0


def slot_accuracy(model: Any, env_kwargs: dict[str, Any], per_slot: int, seed: int) -> pd.DataFrame:
    """Greedy tosses with random grasps at every slot of the 4 x 5 grid, no neighbouring
    boxes (C1F1M0 inside, C2F2M0 along a wall, C3F3M0 in a corner); a paper-state model
    (4-value observation) tosses at its one slot only.

    :param model: anything with SB3's ``predict``, trained on Toss-v0
    :param env_kwargs: ``TossEnv`` arguments (object or size, arm, ``paper_state``)
    :param per_slot: tosses per slot
    :param seed: seed of the scenes and grasps
    :return: one row per slot: ``row``, ``col``, ``tosses``, ``in_slot``, and how many of
        those tosses also ``fits`` (clear of a box at every neighbour's centre), how many
        ``slipped`` in the hand before release, how many were ``released`` and how many of
        those landed in slot (``released_in``), how many of the released ``tumbled`` (rolled
        by more than :data:`TUMBLE_DEG` before coming to rest) and how many of those landed
        in slot (``tumbled_in``)
    """
    from sb3_toss.envs.toss import SLIPPED
    from sb3_toss.envs.toss_env import TossEnv, observes_neighbours
    from sb3_toss.patterns import classify_slot

    if observes_neighbours(model):
        env_kwargs = {**env_kwargs, "observe_neighbours": True}
    env = TossEnv(**env_kwargs)
    env.reset(seed=seed)
    rows, cols = env.world.grid.rows, env.world.grid.cols
    if env.paper_state:
        slots = [tuple(env.target_slot)]
    else:
        slots = [(r, c) for r in range(rows) for c in range(cols)]
    records = []
    for slot in slots:
        pattern = classify_slot(np.zeros((rows, cols), dtype=bool), *slot).name
        hits = fits = slipped = released = released_in = tumbled = tumbled_in = 0
        for _ in range(per_slot):
            obs, _ = env.reset(options={"slot": slot, "cpattern": pattern})
            action, _ = model.predict(obs, deterministic=True)
            info = env.step(action)[4]
            hits += bool(info["in_slot"])
            fits += bool(info["fits"])
            slipped += info["failure"] == SLIPPED
            released += bool(info["released"])
            released_in += bool(info["released"]) and bool(info["in_slot"])
            tumble = bool(info["released"]) and info["theta_roll"] > TUMBLE_DEG
            tumbled += tumble
            tumbled_in += tumble and bool(info["in_slot"])
        records.append(
            {"row": slot[0], "col": slot[1], "tosses": per_slot, "in_slot": hits}
            | {"fits": fits, "slipped": slipped, "released": released, "released_in": released_in}
            | {"tumbled": tumbled, "tumbled_in": tumbled_in}
        )
    env.close()
    return pd.DataFrame(records)
