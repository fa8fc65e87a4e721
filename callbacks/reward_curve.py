"""Record every toss's reward and measurements; draw the reward curve (paper Fig. 5a)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from stable_baselines3.common.callbacks import BaseCallback

# Info keys that are not scalars (slot is a tuple) are written in a flat form.
_FLAT = {"slot": lambda v: f"{v[0]}-{v[1]}"}


class RewardCurveCallback(BaseCallback):
    """Append one CSV row per toss (reward, measurements, grasp, C-pattern) and plot.

    Rows are flushed every ``flush_every`` tosses, so an interrupted run keeps its log.
    Works with any number of vectorised envs (column ``env``).

    :param csv_path: CSV file to append to (created with a header if missing)
    :param stage: label written in column ``stage`` (``"prior"``, ``"main"`` or ``"crowd"``)
    :param flush_every: tosses between writes
    :param verbose: verbosity level
    """

    def __init__(
        self, csv_path: str | Path, stage: str = "main", flush_every: int = 300, verbose: int = 0
    ) -> None:
        super().__init__(verbose)
        self.csv_path = Path(csv_path)
        self.stage = stage
        self.flush_every = int(flush_every)
        self._rows: list[dict[str, Any]] = []
        self._episode = np.zeros(0, dtype=np.int64)

    def _on_training_start(self) -> None:
        self._episode = np.zeros(self.training_env.num_envs, dtype=np.int64)
        if self.csv_path.exists():
            # A resumed run continues the episode count of its log.
            done = pd.read_csv(self.csv_path, usecols=["stage", "env", "episode"])
            done = done[done["stage"] == self.stage]
            for env, group in done.groupby("env"):
                if int(env) < len(self._episode):
                    self._episode[int(env)] = int(group["episode"].max()) + 1

    def _on_step(self) -> bool:
        rewards = self.locals["rewards"]
        dones = self.locals["dones"]
        actions = np.asarray(self.locals.get("actions", np.zeros((len(rewards), 0))))
        for i, info in enumerate(self.locals["infos"]):
            row: dict[str, Any] = {
                "stage": self.stage,
                "timestep": self.num_timesteps,
                "env": i,
                "episode": int(self._episode[i]),
                "reward": float(rewards[i]),
            }
            # The action taken, one column per factor (a0, a1, ...).
            row.update({f"a{k}": int(v) for k, v in enumerate(np.ravel(actions[i]))})
            for key, value in info.items():
                if key in _FLAT:
                    row[key] = _FLAT[key](value)
                elif isinstance(value, bool | int | float | str | np.floating | np.integer):
                    row[key] = value
            self._rows.append(row)
            if dones[i]:
                self._episode[i] += 1
        if len(self._rows) >= self.flush_every:
            self.flush()
        return True

    def _on_training_end(self) -> None:
        self.flush()

    def flush(self) -> None:
        """Write the buffered rows."""
        if not self._rows:
            return
        frame = pd.DataFrame(self._rows)
        self.csv_path.parent.mkdir(parents=True, exist_ok=True)
        header = not self.csv_path.exists()
        if not header:
            # Keep the file's column order; new keys go last.
            columns = list(pd.read_csv(self.csv_path, nrows=0).columns)
            frame = frame.reindex(columns=columns + [c for c in frame if c not in columns])
        frame.to_csv(self.csv_path, mode="a", header=header, index=False)
        self._rows = []


def plot_reward_curve(
    csv_path: str | Path, png_path: str | Path, window: int = 50, title: str | None = None
) -> Path:
    """Total reward per episode (blue) and its moving mean (orange), one panel per stage.

    :param csv_path: CSV written by :class:`RewardCurveCallback`
    :param png_path: image to write
    :param window: episodes in the moving mean
    :param title: figure title
    :return: the image path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frame = pd.read_csv(csv_path)
    stages = [s for s in ("prior", "main", "crowd") if s in set(frame["stage"])]
    fig, axes = plt.subplots(1, len(stages), figsize=(6 * len(stages), 3.6), squeeze=False)
    for ax, stage in zip(axes[0], stages, strict=True):
        part = frame[frame["stage"] == stage]
        # Episodes of parallel envs interleave; order them by when they ended.
        totals = (
            part.groupby(["env", "episode"])
            .agg(total=("reward", "sum"), end=("timestep", "max"))
            .sort_values("end")["total"]
            .to_numpy()
        )
        x = np.arange(1, len(totals) + 1)
        ax.plot(x, totals, color="tab:blue", lw=0.8, label="total reward")
        w = max(1, min(window, len(totals)))
        mean = pd.Series(totals).rolling(w, min_periods=1).mean()
        ax.plot(x, mean, color="tab:orange", lw=2, label=f"mean of {w}")
        ax.set_xlabel("episode")
        ax.set_ylabel("total reward per episode")
        ax.set_title(f"{stage} stage")
        ax.legend(loc="lower right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    png_path = Path(png_path)
    fig.savefig(png_path, dpi=120)
    plt.close(fig)
    return png_path
