"""Toss models on disk: loaded without unpickling anything, unless the file is trusted.

SB3's ``BranchingDQN.load`` (like every SB3 ``load``) unpickles entries of the ``.zip``'s
``data`` file (the policy class, spaces, schedules, replay-buffer class): a crafted file
runs code as it loads. What acting and resuming need is plain data, so
:func:`load_toss_model` reads only that: the JSON fields, the weights through
``torch.load(weights_only=True)`` (SB3's ``set_parameters``), and Toss-v0's spaces rebuilt
from their recorded shape. Replay buffers are saved as NumPy arrays (:func:`save_buffer`),
read back with ``allow_pickle=False``. ``trusted=True`` (``--trust-model`` on the command
line) gives SB3's full load, for models of other shapes from a source you trust.
"""

from __future__ import annotations

import json
import os
import pickle
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from sb3_toss.errors import UsageError, first_line

#: The attribute, saved with a model sb3-toss trains, that names the box it was trained on
TOSS_OBJECT = "toss_object"
#: The attribute, saved likewise, that records the action grid its bins mean (bins per
#: factor and each factor's range in degrees): a model acts on no other grid
TOSS_GRID = "toss_grid"

# Constructor settings read back from the JSON (all plain numbers and strings).
_SETTINGS = (
    "learning_rate", "gamma", "batch_size", "learning_starts", "tau", "target_update_interval",
    "exploration_initial_eps", "exploration_final_eps", "exploration_fraction",
    "max_grad_norm", "td_target", "branch_exploration", "target_candidates", "target_sweeps",
    "gradient_steps", "seed",
)  # fmt: skip
# Counters a resumed run continues from.
_COUNTERS = (
    "num_timesteps", "_total_timesteps", "_n_updates", "_n_calls", "_episode_num",
    "exploration_rate", "_current_progress_remaining", TOSS_OBJECT, TOSS_GRID,
)  # fmt: skip
# What reading a damaged or crafted archive's weights raises (torch refuses pickled code).
_UNREADABLE = (
    pickle.UnpicklingError, RuntimeError, ValueError, TypeError, KeyError, EOFError, OSError,
    zipfile.BadZipFile,
)  # fmt: skip
_POLICY_KWARGS = (
    "net_arch", "dueling", "head", "candidates", "sweeps", "n_critics", "anchors", "action_features",
    "act_candidates", "act_sweeps", "search_starts", "starts_in_training", "landing", "crowd",
)  # fmt: skip


def read_data(path: str | Path) -> dict[str, Any]:
    """The plain JSON fields of an SB3 ``.zip`` (pickled entries left out, never run)."""
    return _plain(_read_raw(Path(path)))


def _plain(raw: dict[str, Any]) -> dict[str, Any]:
    """The entries SB3 stored as plain JSON (the pickled ones are dicts with ``:serialized:``)."""
    return {k: v for k, v in raw.items() if not (isinstance(v, dict) and ":serialized:" in v)}


def _read_raw(path: Path) -> dict[str, Any]:
    """The ``data`` file as JSON, pickled entries still encoded (never decoded here)."""
    if not path.is_file():
        raise UsageError(f"model file {str(path)!r} not found")
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise UsageError(f"{path}: not an SB3 model ({first_line(exc)})") from None
    if not isinstance(data, dict):
        raise UsageError(f"{path}: not an SB3 model (its data is not an object)")
    return data


def _toss_spaces(raw: dict[str, Any], path: Path) -> tuple[Any, Any]:
    """Toss-v0's spaces, checked against the plain fields SB3 records of the pickled ones."""
    from gymnasium import spaces

    from sb3_toss.envs.toss_env import ACTION_NVEC, OBS_SHAPES

    obs, act = raw.get("observation_space"), raw.get("action_space")
    shape = obs.get("_shape") if isinstance(obs, dict) else None
    nvec = act.get("nvec") if isinstance(act, dict) else None
    if shape not in [list(s) for s in OBS_SHAPES.values()]:
        shapes = ", ".join(map(str, OBS_SHAPES.values()))
        raise UsageError(f"{path}: observation shape {shape} is not Toss-v0's: {shapes}")
    try:
        nvec = tuple(int(v) for v in str(nvec).strip("[]").split())
    except ValueError:
        nvec = None
    if nvec != ACTION_NVEC:
        raise UsageError(f"{path}: action space {nvec} is not MultiDiscrete{list(ACTION_NVEC)}")
    return (
        spaces.Box(-1.0, 1.0, shape=tuple(shape), dtype=np.float32),
        spaces.MultiDiscrete(list(ACTION_NVEC)),
    )


def load_toss_model(path: str | Path, trusted: bool = False, device: str = "cpu") -> Any:
    """A BranchingDQN trained on Toss-v0, ready to act (``predict``).

    :param path: the ``.zip``
    :param trusted: SB3's full load, which unpickles (runs) code in the file
    :param device: torch device
    """
    from sb3_toss.bdqn import BranchingDQN

    path = Path(path)
    if not path.is_file():
        raise UsageError(f"model file {str(path)!r} not found")
    if trusted:
        try:
            model = BranchingDQN.load(path, device=device)
        except Exception as exc:  # noqa: BLE001 - any unreadable file is the user's bad input
            raise UsageError(f"{path}: not a BranchingDQN model ({first_line(exc)})") from None
        from sb3_toss.envs.toss_env import ACTION_NVEC

        nvec = tuple(int(v) for v in getattr(model.action_space, "nvec", ()))
        if nvec != ACTION_NVEC:
            raise UsageError(f"{path}: action space {nvec} is not MultiDiscrete{list(ACTION_NVEC)}")
        check_toss_grid(getattr(model, TOSS_GRID, None), str(path))
        return model
    raw = _read_raw(path)
    data = _plain(raw)
    observation_space, action_space = _toss_spaces(raw, path)
    check_toss_grid(data.get(TOSS_GRID), str(path))
    kwargs = data.get("policy_kwargs") or {}
    if not isinstance(kwargs, dict) or not set(kwargs) <= set(_POLICY_KWARGS):
        raise UsageError(
            f"{path}: policy settings {kwargs!r} are not BranchingDQN's "
            "(load it with --trust-model if you trust the file)"
        )
    buffer = {}
    if kwargs.get("landing") is not None:  # its one buffer, known by name: nothing unpickled
        from sb3_toss.envs.landing import LandingReplayBuffer

        buffer = {"replay_buffer_class": LandingReplayBuffer}
    model = BranchingDQN(
        "MlpPolicy",
        None,
        policy_kwargs=kwargs,
        device=device,
        _init_setup_model=False,
        **buffer,
        **{k: data[k] for k in _SETTINGS if k in data},
    )
    model.observation_space, model.action_space, model.n_envs = observation_space, action_space, 1
    model.buffer_size = 1  # acting needs no replay memory
    try:
        model._setup_model()
    except (TypeError, ValueError) as exc:  # settings our policy does not take
        raise UsageError(f"{path}: not a BranchingDQN toss model ({first_line(exc)})") from None
    try:
        restore(model, path, data)
    except _UNREADABLE as exc:
        raise UsageError(f"{path}: not a BranchingDQN toss model ({first_line(exc)})") from None
    return model


def restore(model: Any, path: str | Path, data: dict[str, Any] | None = None) -> None:
    """Weights, optimizer state and counters of a saved model into ``model`` (built with the
    same settings), with nothing unpickled."""
    data = read_data(path) if data is None else data
    with warnings.catch_warnings():
        # A refused pickle is reported by the caller in one line; torch's own note on it
        # would add two more lines to stderr.
        warnings.filterwarnings("ignore", category=UserWarning, module="torch._weights_only")
        model.set_parameters(str(path), exact_match=True, device=model.device)
    for key in _COUNTERS:
        if key in data:
            setattr(model, key, data[key])


def toss_grid() -> dict[str, list]:
    """This version's action grid, as :data:`TOSS_GRID` records it."""
    from sb3_toss.envs.toss_env import action_grid

    return action_grid()


def check_toss_grid(record: Any, source: str) -> None:
    """Refuse a model whose recorded action grid is not this version's. A model with no
    record was trained before grids were recorded, on the first, narrower grid: every
    ``BranchingDQN`` made on ``Toss-v0`` since records its env's."""
    from sb3_toss.envs.toss_env import FIRST_RANGES_DEG

    if record is None:
        raise UsageError(
            f"{source} records no action grid: it was trained before models recorded theirs, "
            f"on the grid {[list(r) for r in FIRST_RANGES_DEG]} (degrees), not this "
            f"version's {toss_grid()['ranges_deg']}; train it again"
        )
    if record != toss_grid():
        ranges = record.get("ranges_deg") if isinstance(record, dict) else record
        raise UsageError(
            f"{source} was trained on the action grid {ranges} (degrees), not this version's "
            f"{toss_grid()['ranges_deg']}: its bins would toss other angles"
        )


def check_trained_object(model: Any, name: str, source: str) -> None:
    """Refuse a model recorded as trained on another object than the one it tosses."""
    record = getattr(model, TOSS_OBJECT, None)
    if isinstance(record, dict) and record.get("name") not in (None, name):
        raise UsageError(
            f"{source} was trained for {record['name']}, not {name} (give it as "
            f"--models {record['name']}=PATH, or train one for {name})"
        )


def save_buffer(buffer: Any, path: str | Path) -> None:
    """A replay buffer's arrays and position as ``.npz`` (no pickle; see :func:`load_buffer`)."""
    path = Path(path)
    arrays = {k: v for k, v in vars(buffer).items() if isinstance(v, np.ndarray)}
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as f:
        np.savez(f, _pos=np.int64(buffer.pos), _full=np.bool_(buffer.full), **arrays)
    os.replace(tmp, path)


def load_buffer(buffer: Any, path: str | Path) -> None:
    """Fill ``buffer`` (built like the saved one) from :func:`save_buffer`'s file."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as saved:
            for key in saved.files:
                if key.startswith("_"):
                    continue
                mine = getattr(buffer, key, None)
                value = saved[key]
                if not isinstance(mine, np.ndarray) or mine.shape != value.shape:
                    raise UsageError(
                        f"{path}: array {key} {value.shape} does not fit this run's buffer"
                    )
                setattr(buffer, key, value.astype(mine.dtype, copy=False))
            buffer.pos, buffer.full = int(saved["_pos"]), bool(saved["_full"])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        if isinstance(exc, UsageError):
            raise
        raise UsageError(f"{path}: not a saved replay buffer ({first_line(exc)})") from None
