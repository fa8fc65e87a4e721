"""Branching Q-networks for MultiDiscrete action spaces (Tavakoli et al., 2018)."""

import importlib
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    FlattenExtractor,
    create_mlp,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.dqn.policies import DQNPolicy
from torch import nn
from torch.nn import functional as F

from sb3_toss.errors import UsageError

#: Q-head architectures: one independent head per factor, heads that see earlier choices, or
#: one Q(s, a) that takes the whole action as input
HEADS = ("branching", "sequential", "critic")
PREFIX_CODES = ("onehot", "value")
#: Action features a critic can take besides the bins, by name: ``"module:Class"`` of an
#: ``nn.Module`` without parameters that maps 0-based bins ``(..., n_branches)`` to
#: ``(..., n_features)`` floats (entry points, as Gymnasium's registry, so that this module
#: imports no env)
ACTION_FEATURES: dict[str, str] = {"toss-ballistic": "sb3_toss.envs.ballistic:TossFeatures"}


def register_action_features(name: str, entry_point: str) -> None:
    """
    Make ``policy_kwargs={"head": "critic", "action_features": name}`` available.

    :param name: the name models record
    :param entry_point: ``"module:Class"`` of the features module (built without arguments)
    """
    ACTION_FEATURES[str(name)] = str(entry_point)


#: Search starts a critic can take from the observation instead of its fixed random ones, by
#: name: ``"module:Class"`` of an ``nn.Module`` built with the spec's other entries, called
#: as ``module(features, k)`` -> 0-based bins ``(batch, k, n_branches)``
SEARCH_STARTS: dict[str, str] = {"toss-aimed": "sb3_toss.envs.ballistic:AimedStarts"}

#: What a landing critic's minibatches carry about each toss (``samples.landings``, in this
#: order): released (0/1), stayed on the shelf (0/1), where the box came to rest along the
#: swing plane (m), its signed errors along and across the plane from the aimed slot (m),
#: and whether it rests upright in that slot (0/1)
LANDING_FIELDS = ("released", "on_shelf", "landing_s", "dx", "dy", "in_slot")
#: Outputs of a landing critic per action: logits of release and of staying on the shelf;
#: mean and log-variance of the rest position along the plane (beyond the action features'
#: ``landing_prior``, if they have one) and across it; logit of resting upright in the slot
#: when the box comes to rest within the window of its centre
LANDING_OUTPUTS = 7
#: Half-widths (m) of the histograms a landing critic with a ``bin`` width predicts: the rest
#: position along the plane beyond the landing prior, and across the plane. Each histogram
#: has one overflow bin more on either side for the rest positions outside it.
HISTOGRAM_SPAN = (0.40, 0.15)
#: Range the log-variances of a landing critic are clamped to (m^2, as e^x)
LOG_VAR_RANGE = (-12.0, 4.0)
#: A training-time search keeps this many of its starts from a rough pass over all of them (in
#: bfloat16 where the CPU is fast at it, else the first critic of an ensemble alone) and takes
#: its values (and its choice) from the full pass over those alone
SCREEN_KEEP = 64


def _fast_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 natively (AVX512-BF16, which every CPU with AMX
    has too): there a bfloat16 pass costs about half a float32 one; elsewhere it would cost
    more, and is not used. PyTorch's own check, private, hence the guard."""
    check = getattr(th.cpu, "_is_avx512_bf16_supported", None)
    try:
        return bool(check is not None and check())
    except RuntimeError:
        return False


FAST_BFLOAT16 = _fast_bfloat16()


#: A crowd ranker's defaults: the landing critic's best ``k`` actions it ranks, its hidden
#: layers, where the observation codes the target's neighbourhood (columns
#: ``cells[0]:cells[1]``: Toss-v0's ``observe_neighbours`` layout, 1 where a box stands),
#: whether it also takes the critic's own value of the action (its logit) as an input, and
#: whether it also takes a touch head's opinion of which of the eight cells the toss would
#: reach into (``touch``, learned from every toss in the open container)
CROWD_DEFAULTS: dict[str, Any] = {
    "k": 32,
    "net_arch": [128, 128],
    "cells": [4, 12],
    "value": False,
    "touch": False,
    "pick": "ranker",
    "playbook": None,
    "diagonal": False,
    "open": False,
}
#: Which of the eight cells (row-major around the target, Toss-v0's ``observe_neighbours``
#: order) are the target's four sides: a box there is a movable contact of its C-pattern
SIDE_CELLS = (1, 3, 4, 6)
#: Most boxes beside a slot: a playbook keeps one action per slot for 1 to 4 of them (and,
#: with ``diagonal``, one for a slot with boxes in its diagonal cells alone)
MAX_SIDES = 4
#: How a crowd ranker chooses among the critic's ``k`` best where a box stands around the
#: target: by the ranker's logit, or by the touch head alone (``"touch"``, needs ``touch``):
#: the critic's probability of landing in the slot times the touch head's that the toss meets
#: none of the cells that hold a box, which needs no crowd stage
CROWD_PICKS = ("ranker", "touch")
#: What a touch head learns for each of the eight cells, from ``Toss-v0(cell_hits=True)``'s
#: depths (flight, then shelf): that the box's path reached more than this far (m) into a box
#: standing there. In flight any reach counts: a box met in the air is thrown off its course;
#: on the shelf a graze of a centimetre is a box sliding along its neighbour into the slot.
TOUCH_DEPTHS = (0.0, 0.01)


def touch_targets(hits: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """
    What a touch head learns from ``Toss-v0(cell_hits=True)``'s depths.

    :param hits: depths, shape ``(n, 16)`` (flight, then shelf; NaN outside the grid)
    :return: whether the path reached further than :data:`TOUCH_DEPTHS` into each cell, and
        whether the cell lies inside the grid (bool, both of the shape of ``hits``)
    """
    depth = th.as_tensor(TOUCH_DEPTHS, dtype=hits.dtype, device=hits.device)
    reached = th.nan_to_num(hits, nan=-1.0) > depth.repeat_interleave(hits.shape[-1] // 2)
    return reached, ~th.isnan(hits)


def book_slot(obs: th.Tensor, rows: int, cols: int) -> tuple[th.Tensor, th.Tensor]:
    """Each observation's target slot as a row of a book (``rows * cols``, row-major) and
    whether the target is a slot's centre inside the grid: shapes (batch,) and (batch,)."""
    # The target (last two values) is a slot's centre scaled to [-1, 1] over the grid.
    where = (obs[:, -2:] + 1.0) / 2.0 * obs.new_tensor([rows, cols]) - 0.5
    cell = where.round()
    centre = ((where - cell).abs() < 1e-3).all(dim=1)
    r = cell[:, 0].clamp(0, rows - 1).long()
    c = cell[:, 1].clamp(0, cols - 1).long()
    inside = (cell[:, 0] >= 0) & (cell[:, 0] < rows) & (cell[:, 1] >= 0) & (cell[:, 1] < cols)
    return r * cols + c, centre & inside


def _check_crowd(
    crowd: Any, landing: Any, observation_space: spaces.Space
) -> dict[str, Any] | None:
    """A ``crowd`` spec with its defaults filled in (``None``: no crowd ranker)."""
    if crowd is None:
        return None
    if not isinstance(crowd, dict) or not set(crowd) <= set(CROWD_DEFAULTS):
        raise UsageError(
            f"crowd={crowd!r}: expected a dict with keys among {sorted(CROWD_DEFAULTS)}"
        )
    if landing is None:
        raise UsageError("crowd=... ranks a landing critic's actions: it needs landing=...")
    spec = {**CROWD_DEFAULTS, **crowd}
    k, arch, cells = spec["k"], spec["net_arch"], spec["cells"]
    shape = getattr(observation_space, "shape", None)
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise UsageError(f"crowd k={k!r} must be a positive integer")
    if not isinstance(arch, (list, tuple)) or not all(
        isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in arch
    ):
        raise UsageError(f"crowd net_arch={arch!r} must be a list of positive layer sizes")
    if (
        not isinstance(cells, (list, tuple))
        or len(cells) != 2
        or shape is None
        or len(shape) != 1
        or not 0 <= cells[0] < cells[1] < shape[0]
    ):
        raise UsageError(
            f"crowd cells={cells!r}: need [start, stop] columns inside the {shape} observation, "
            "the target's after them (Toss-v0 with observe_neighbours=True: [4, 12])"
        )
    for key in ("value", "touch", "diagonal", "open"):
        if not isinstance(spec[key], bool):
            raise UsageError(f"crowd {key}={spec[key]!r} must be true or false")
    if spec["touch"] and cells[1] - cells[0] != 8:
        raise UsageError(f"crowd touch=True needs the eight cells around the target: cells={cells}")
    if spec["pick"] not in CROWD_PICKS:
        raise UsageError(f"crowd pick={spec['pick']!r}: expected one of {CROWD_PICKS}")
    if spec["pick"] == "touch" and not spec["touch"]:
        raise UsageError("crowd pick='touch' needs the touch head: touch=True")
    book = spec["playbook"]
    if book is not None:
        if (
            not isinstance(book, (list, tuple))
            or len(book) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in book)
        ):
            raise UsageError(f"crowd playbook={book!r}: expected the grid's [rows, cols]")
        if cells[1] - cells[0] != 8:
            raise UsageError(f"crowd playbook needs the eight cells around the target: {cells}")
        book = [int(v) for v in book]
    elif spec["diagonal"] or spec["open"]:
        key = "diagonal" if spec["diagonal"] else "open"
        raise UsageError(f"crowd {key}=True is an entry of the playbook: it needs playbook=...")
    return {
        "playbook": book,
        "diagonal": spec["diagonal"],
        "open": spec["open"],
        "k": int(k),
        "net_arch": [int(v) for v in arch],
        "cells": [int(c) for c in cells],
        "value": spec["value"],
        "touch": spec["touch"],
        "pick": spec["pick"],
    }


def _normal_cdf(x: th.Tensor) -> th.Tensor:
    # Through erf rather than torch.special.ndtr: ONNX exports erf.
    return 0.5 * (1.0 + th.erf(x * 0.7071067811865476))


def _build(registry: dict[str, str], name: Any, what: str, **kwargs: Any) -> nn.Module:
    """The module registered as ``name`` in ``registry``, built with ``kwargs``."""
    if not isinstance(name, str) or name not in registry:
        raise UsageError(f"{what}: expected one of {', '.join(map(repr, registry))}")
    module, _, attr = registry[name].partition(":")
    try:
        return getattr(importlib.import_module(module), attr)(**kwargs)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"{what}: {exc}") from None


def make_search_starts(spec: dict[str, Any]) -> nn.Module:
    """The search-starts module of ``spec`` (``{"name": ..., **its arguments}``)."""
    if not isinstance(spec, dict):
        raise UsageError(f"search_starts={spec!r}: expected {{'name': ..., **arguments}}")
    kwargs = {k: v for k, v in spec.items() if k != "name"}
    return _build(SEARCH_STARTS, spec.get("name"), f"search_starts={spec!r}", **kwargs)


def make_action_features(name: str) -> nn.Module:
    """The features module registered as ``name``."""
    return _build(ACTION_FEATURES, name, f"action_features={name!r}")


def check_multidiscrete(action_space: spaces.Space, owner: str = "BranchingDQN") -> None:
    """
    Raise a readable error unless ``action_space`` is a 1-D ``MultiDiscrete`` space.

    :param action_space: The action space to check
    :param owner: Name used in the error message
    """
    if not isinstance(action_space, spaces.MultiDiscrete):
        raise TypeError(
            f"{owner} needs a MultiDiscrete action space, got {action_space!r}. "
            "Use stable_baselines3.DQN for Discrete actions."
        )
    if len(action_space.nvec.shape) != 1:
        raise UsageError(
            f"{owner} needs a MultiDiscrete action space with a 1-D nvec, "
            f"got {action_space!r} with nvec of shape {action_space.nvec.shape}"
        )


def dueling_aggregate(
    value: th.Tensor, advantages: th.Tensor, branch_index: th.Tensor, nvec: th.Tensor
) -> th.Tensor:
    """
    Dueling aggregation of BDQ, done on all branches at once.

    ``Q_d(s, a) = V(s) + A_d(s, a) - mean_a' A_d(s, a')`` for every branch ``d``.

    :param value: State value, shape ``(batch, 1)``
    :param advantages: Concatenated advantages of all branches, shape ``(batch, sum(nvec))``
    :param branch_index: Branch of every advantage column, shape ``(sum(nvec),)``
    :param nvec: Number of actions of every branch, shape ``(n_branches,)``
    :return: Concatenated Q-values, shape ``(batch, sum(nvec))``
    """
    sums = advantages.new_zeros(advantages.shape[0], nvec.shape[0]).index_add_(
        1, branch_index, advantages
    )
    means = sums / nvec.to(advantages.dtype)
    return value + advantages - means[:, branch_index]


def _check_landing(
    landing: Any, head: str, search_starts: Any, n_critics: int, anchors: int
) -> tuple[tuple[float, float], float | None]:
    """The window and histogram bin width of a ``landing`` spec (``(0, 0)`` and ``None``
    without one; ``None`` bin: Gaussian rest positions), or a clear error."""
    if landing is None:
        return (0.0, 0.0), None
    if not isinstance(landing, dict) or not set(landing) <= {"window", "bin"}:
        raise UsageError(f"landing={landing!r}: expected {{'window': [along, across], 'bin': m}}")
    if head != "critic" or search_starts is None or int(anchors):
        raise UsageError(
            f"landing={landing!r} needs head='critic' with search_starts (they read the "
            "target) and no anchors"
        )
    window = landing.get("window", DEFAULT_LANDING_WINDOW)
    if (
        not isinstance(window, (list, tuple))
        or len(window) != 2
        or not all(_positive(w) for w in window)
    ):
        raise UsageError(f"landing window={window!r}: expected two positive distances in m")
    width = landing.get("bin")
    if width is not None and not (_positive(width) and width <= min(HISTOGRAM_SPAN) / 2):
        raise UsageError(
            f"landing bin={width!r}: expected None or a bin width in m, above 0 and at most "
            f"{min(HISTOGRAM_SPAN) / 2}"
        )
    return (float(window[0]), float(window[1])), None if width is None else float(width)


def _positive(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and x > 0


def _window_mass(logits: th.Tensor, edges: th.Tensor, lo: th.Tensor, hi: th.Tensor) -> th.Tensor:
    """Probability of the interval ``[lo, hi]`` under a histogram: softmax of ``logits``
    (``(..., len(edges) + 1)``, an overflow bin at either end) over bins with ``edges``, each
    bin's mass spread evenly over it; the overflow bins count for nothing."""
    inner = th.softmax(logits, dim=-1)[..., 1:-1]
    left, right = edges[:-1], edges[1:]
    overlap = th.minimum(right, hi.unsqueeze(-1)) - th.maximum(left, lo.unsqueeze(-1))
    return (inner * overlap.clamp(min=0.0) / (right - left)).sum(dim=-1)


def histogram_target(x: th.Tensor, edges: th.Tensor, sigma: float) -> th.Tensor:
    """The histogram (with its two overflow bins) of a Gaussian of std ``sigma`` at each ``x``:
    the cross-entropy target of a histogram density (HL-Gauss; Imani and White 2018,
    "Improving Regression Performance with Distributional Losses")."""
    cdf = _normal_cdf((edges - x.unsqueeze(-1)) / sigma)
    zero, one = cdf.new_zeros(cdf.shape[:-1] + (1,)), cdf.new_ones(cdf.shape[:-1] + (1,))
    return th.diff(th.cat([zero, cdf, one], dim=-1), dim=-1)


#: Landing errors (m) along and across the plane within which a landing critic counts a box
#: as at its slot (a slot's clearance around the box, about; ``benchmarks/landing_head.py``)
DEFAULT_LANDING_WINDOW = (0.04, 0.03)


class BranchingQNetwork(BasePolicy):
    """
    Action-branching Q-network: a shared torso and one linear head per action factor.

    The heads of all branches are held as a single ``nn.Linear`` with ``sum(nvec)`` outputs
    (rows ``offsets[d]:offsets[d] + nvec[d]`` are branch ``d``). This is the same function as
    separate heads, but lets the training step work on all branches with one matmul and one
    ``gather`` instead of a Python loop.

    :param observation_space: Observation space
    :param action_space: Action space (``MultiDiscrete`` with a 1-D ``nvec``)
    :param features_extractor: Network to extract features
    :param features_dim: Number of features
    :param net_arch: Hidden layer sizes of the shared torso (default ``[256, 256]``)
    :param activation_fn: Activation function
    :param dueling: Whether to use the dueling aggregation
        ``Q_d = V + A_d - mean(A_d)`` with one state-value head shared by all branches
        (branching heads only)
    :param normalize_images: Whether to normalize images or not,
         dividing by 255.0 (True by default)
    :param head: ``"branching"``: one linear head per factor on the torso (BDQ);
        ``"sequential"``: head ``d`` also sees one-hot codes of the bins chosen for factors
        ``< d`` and is a small MLP, so the factors' values can depend on each other (Metz et
        al., "Discrete Sequential Prediction of Continuous Actions for Deep RL", 2017,
        https://arxiv.org/abs/1705.05035); greedy actions are decoded factor by factor;
        ``"critic"``: one value ``Q(s, a)`` from an MLP that takes the features and the whole
        action (every bin scaled to [-1, 1]) as input, maximised as QT-Opt does by search
        rather than by a closed-form argmax: the best of ``candidates`` fixed sampled actions,
        then ``sweeps`` rounds of coordinate ascent (every bin of one factor tried, the others
        held). Its per-factor values are those of the greedy action with that one factor
        changed, so their per-factor argmax is the greedy action once the ascent has converged
    :param head_arch: Hidden layer sizes of each sequential head (default ``[128]``)
    :param prefix_code: How a sequential head sees an earlier choice: ``"onehot"`` (one
        input per bin) or ``"value"`` (one input per factor, the bin scaled to [-1, 1], so
        that neighbouring bins, such as neighbouring joint angles, look alike)
    :param candidates: Sampled actions the critic's greedy search starts from
    :param act_candidates: Sampled starts of the search when acting deterministically
        (evaluation, deployment, export; default ``candidates``): the first ``candidates``
        are the training search's, the rest a further fixed draw
    :param act_sweeps: Rounds of coordinate ascent when acting deterministically (default
        ``sweeps``)
    :param search_starts: take the search's ``candidates`` starts from the observation
        (``{"name": ..., **arguments}`` of :data:`SEARCH_STARTS`, for instance
        ``"toss-aimed"``: actions whose ballistic landing is at the target) instead of the
        fixed random ones, when acting deterministically (evaluation, deployment, export)
    :param starts_in_training: use ``search_starts`` in training's search too (exploration's
        greedy actions and the TD target's), not only when acting
    :param sweeps: Rounds of coordinate ascent after the sampled start
    :param n_critics: Critics, each with its own torso, trained on the same targets; the
        search maximises their minimum (pessimism against the search's own overestimates).
        Landing critics are an ensemble instead: each learns the same landings from its own
        initial weights, and the value is their mean probability of success
    :param anchors: Further search starts taken from actions tried (``anchor_actions``,
        saved with the weights; :class:`~sb3_toss.bdqn.BranchingDQN` refreshes them from its
        replay buffer at every target update), where the critic's values rest on data
    :param action_features: the critic also takes these features of the action as input (a
        name of :data:`ACTION_FEATURES`, for instance ``"toss-ballistic"``: where
        ``Toss-v0``'s swing would land the box in flight without bounce), so that it learns
        what the features leave out rather than the whole of it
    :param landing: the critic predicts where the box lands instead of the reward
        (``{"window": [along, across]}``, default :data:`DEFAULT_LANDING_WINDOW`): its value is
        the probability that the toss lands the box upright in the observed target slot
        (:meth:`success`), trained on the tosses' landings (:data:`LANDING_FIELDS`, from a
        replay buffer whose samples carry them, such as
        :class:`~sb3_toss.envs.landing.LandingReplayBuffer`). Needs ``search_starts``, which
        read the target's distance from the observation. The rest positions along and across
        the plane are Gaussians, or with ``{"bin": width}`` histograms of that bin width (m)
        over :data:`HISTOGRAM_SPAN`, trained by cross-entropy (HL-Gauss), which can take any
        shape: bounces that end short or long of the slot
    :param crowd: a crowd ranker for a landing critic (``{"k": ..., "net_arch": ...,
        "cells": ..., "value": ...}``, defaults :data:`CROWD_DEFAULTS`): the critic no
        longer sees the observation's neighbourhood columns, and when a box stands in one of
        them the deterministic action is the one of the critic's ``k`` best that a small
        classifier of the whole observation and the action (with ``value``, also the
        critic's own value of it) rates most likely to land in the slot.
        Trained on tosses among boxes only (``BranchingDQN(crowd_training=True)``);
        with no box around the target, or before the ranker has been trained, the critic
        acts alone. With ``touch``, a touch head (:meth:`touch_logits`) learns beside the
        critic, from the open container's tosses (``Toss-v0(cell_hits=True)``), which of the
        eight cells each action's box reaches into, and the ranker also reads its opinion of
        the cells that hold a box
    """

    action_space: spaces.MultiDiscrete

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.MultiDiscrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        dueling: bool = False,
        normalize_images: bool = True,
        head: str = "branching",
        head_arch: list[int] | None = None,
        prefix_code: str = "onehot",
        candidates: int = 2048,
        sweeps: int = 2,
        n_critics: int = 1,
        anchors: int = 0,
        action_features: str | None = None,
        act_candidates: int | None = None,
        act_sweeps: int | None = None,
        search_starts: dict[str, Any] | None = None,
        starts_in_training: bool = False,
        landing: dict[str, Any] | None = None,
        crowd: dict[str, Any] | None = None,
    ) -> None:
        check_multidiscrete(action_space, type(self).__name__)
        window, bin_width = _check_landing(landing, head, search_starts, n_critics, anchors)
        crowd = _check_crowd(crowd, landing, observation_space)
        if search_starts is not None and head != "critic":
            raise UsageError(f"search_starts={search_starts!r} needs head='critic'")
        if (act_candidates is not None and int(act_candidates) < 1) or (
            act_sweeps is not None and int(act_sweeps) < 0
        ):
            raise UsageError(
                f"act_candidates={act_candidates}, act_sweeps={act_sweeps}: need "
                "act_candidates >= 1, act_sweeps >= 0 (or None)"
            )
        if action_features is not None and head != "critic":
            raise UsageError(f"action_features={action_features!r} needs head='critic'")
        if int(anchors) < 0 or (int(anchors) and head != "critic"):
            raise UsageError(f"anchors={anchors}: 0, or a positive number with head='critic'")
        if int(n_critics) < 1:
            raise UsageError(f"n_critics={n_critics} must be at least 1")
        if int(candidates) < 1 or int(sweeps) < 0:
            raise UsageError(
                f"candidates={candidates}, sweeps={sweeps}: need candidates >= 1, sweeps >= 0"
            )
        if prefix_code not in PREFIX_CODES:
            raise UsageError(
                f"prefix_code={prefix_code!r}: expected one of {', '.join(map(repr, PREFIX_CODES))}"
            )
        if head not in HEADS:
            raise UsageError(f"head={head!r}: expected one of {', '.join(map(repr, HEADS))}")
        if head != "branching" and dueling:
            raise UsageError("dueling aggregation needs head='branching'")
        super().__init__(
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
        )

        if net_arch is None:
            net_arch = [256, 256]

        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.features_dim = features_dim
        self.dueling = dueling
        self.head = head
        self.head_arch = list(head_arch) if head_arch is not None else [128]
        self.prefix_code = prefix_code
        self.candidates = int(candidates)
        self.act_candidates = int(act_candidates) if act_candidates is not None else None
        self.act_sweeps = int(act_sweeps) if act_sweeps is not None else None
        self.sweeps = int(sweeps)
        self.n_critics = int(n_critics)
        self.anchors = int(anchors)
        self.action_features = action_features
        self.search_starts = dict(search_starts) if search_starts is not None else None
        self.starts_module = make_search_starts(search_starts) if search_starts else None
        self.starts_in_training = bool(starts_in_training)
        self.landing = dict(landing) if landing is not None else None
        self.crowd = crowd
        self.landing_window = window
        self.landing_bin = bin_width
        n_landing = LANDING_OUTPUTS
        if bin_width is not None:
            # Edges of the two histograms, and their outputs: release, shelf, the bins along
            # (with the overflow bins), the bins across, upright in the slot.
            for name, span in zip(("along_edges", "across_edges"), HISTOGRAM_SPAN, strict=True):
                n = round(2 * span / bin_width)
                self.register_buffer(name, th.linspace(-span, span, n + 1), persistent=False)
            self.n_along = len(self.along_edges) + 1
            n_landing = 2 + self.n_along + (len(self.across_edges) + 1) + 1
        features = make_action_features(action_features) if action_features else None
        self.features_module = features

        nvec = np.asarray(self.action_space.nvec, dtype=np.int64)
        self.n_branches = len(nvec)
        self.max_actions = int(nvec.max())
        n_outputs = int(nvec.sum())
        offsets = np.concatenate([[0], np.cumsum(nvec)[:-1]])
        # Inputs a sequential head gets for the choices before it.
        code_width = offsets if prefix_code == "onehot" else np.arange(len(nvec))

        # The critic's torso sees the action too: one input per factor; a critic with a crowd
        # ranker does not see the neighbourhood's columns.
        cells = crowd["cells"][1] - crowd["cells"][0] if crowd is not None else 0
        action_in = len(nvec) if head == "critic" else 0
        if features is not None:
            action_in += int(features(th.zeros(1, len(nvec), dtype=th.long)).shape[-1])
        torso_in = self.features_dim - cells + action_in
        self.torso = nn.Sequential(*create_mlp(torso_in, -1, net_arch, activation_fn))
        last_dim = net_arch[-1] if len(net_arch) > 0 else torso_in
        self.latent_dim = last_dim
        if head == "critic":
            self.heads = nn.Linear(last_dim, n_landing if landing is not None else 1)
            # More critics, each with its own torso: the search maximises their minimum.
            self.more_critics = nn.ModuleList(
                nn.Sequential(
                    *create_mlp(
                        torso_in, n_landing if landing is not None else 1, net_arch, activation_fn
                    )
                )
                for _ in range(self.n_critics - 1)
            )
        elif head == "branching":
            self.heads: nn.Module = nn.Linear(last_dim, n_outputs)
        else:
            self.heads = nn.ModuleList(
                nn.Sequential(
                    *create_mlp(
                        last_dim + int(code_width[d]), int(nvec[d]), self.head_arch, activation_fn
                    )
                )
                for d in range(self.n_branches)
            )
        self.value_head = nn.Linear(last_dim, 1) if dueling else None
        # The crowd ranker: a logit of landing in the slot among the boxes the whole
        # observation shows, for an action (its bins and features).
        touch = crowd is not None and crowd["touch"]
        n_touch = 2 * cells  # per cell: reached in flight, reached on the shelf
        self.crowd_net = (
            nn.Sequential(
                *create_mlp(
                    self.features_dim + action_in + int(crowd["value"]) + touch * (1 + n_touch),
                    1,
                    crowd["net_arch"],
                    activation_fn,
                )
            )
            if crowd is not None
            else None
        )
        # The touch head: for an action, logits that the box's path reaches into a box in
        # each of the eight cells (TOUCH_DEPTHS), from what the critic sees. Trained on the
        # open container's tosses, where every toss shows every cell.
        self.touch_net = (
            nn.Sequential(*create_mlp(torso_in, n_touch, crowd["net_arch"], activation_fn))
            if touch
            else None
        )
        if crowd is not None:
            # Saved with the weights: an untrained ranker (a model saved before its crowd
            # stage) leaves every action to the critic.
            self.register_buffer("crowd_ready", th.tensor(False))
        if crowd is not None and crowd["playbook"] is not None:
            # One action (0-based bins) per slot and number of boxes beside it (first, with
            # ``diagonal``, none beside but one in a diagonal cell), -1 where none was chosen;
            # saved with the weights.
            rows, cols = crowd["playbook"]
            depth = MAX_SIDES + int(crowd["diagonal"])
            book = th.full((rows * cols, depth, len(nvec)), -1, dtype=th.int64)
            self.register_buffer("playbook", book)
            if crowd["open"]:
                # One action per slot for a target with no box in any of its eight cells (the
                # open container), -1 where the critic's own choice was kept; saved too.
                self.register_buffer("open_book", th.full((rows * cols, len(nvec)), -1))

        # Buffers (not parameters) so they follow .to(device) and are rebuilt on load from nvec.
        self.register_buffer("nvec", th.as_tensor(nvec), persistent=False)
        # Plain ints for shapes: a traced or exported graph must not read them from a tensor.
        self.bins = tuple(int(n) for n in nvec)
        self.register_buffer("offsets", th.as_tensor(offsets, dtype=th.int64), persistent=False)
        self.register_buffer(
            "code_width", th.as_tensor(code_width, dtype=th.int64), persistent=False
        )
        self.register_buffer(
            "branch_index",
            th.repeat_interleave(th.arange(self.n_branches), th.as_tensor(nvec)),
            persistent=False,
        )
        self.register_buffer(
            "action_start",
            th.as_tensor(np.asarray(self.action_space.start, dtype=np.int64)),
            persistent=False,
        )
        # Maps the padded (n_branches, max_actions) grid onto flat columns; padding points at an
        # extra -inf column so argmax over the padded grid never picks a non-existent action.
        pad_index = np.full((self.n_branches, self.max_actions), n_outputs, dtype=np.int64)
        for d, (offset, n) in enumerate(zip(offsets, nvec, strict=True)):
            pad_index[d, :n] = np.arange(offset, offset + n)
        self.register_buffer("pad_index", th.as_tensor(pad_index.reshape(-1)), persistent=False)
        if head == "critic":
            # A fixed draw, so that the greedy action is a function of the weights alone
            # (identical after save/load, whatever the global seed).
            gen = th.Generator().manual_seed(0)
            start = th.stack(
                [th.randint(int(n), (self.candidates,), generator=gen) for n in nvec], dim=1
            )
            start = th.cat([start, self._more_starts(self.act_candidates)])
            self.register_buffer("start_actions", start, persistent=False)
            if self.anchors:
                # Saved (persistent): the greedy action depends on them. Until the first
                # refresh they repeat the first fixed starts.
                anchor = start[th.arange(self.anchors) % self.candidates].clone()
                self.register_buffer("anchor_actions", anchor)

    def extract_features(
        self, obs: PyTorchObs, features_extractor: BaseFeaturesExtractor
    ) -> th.Tensor:
        """The features every head reads; with a crowd ranker, without the neighbourhood's
        columns (the critic learns in an empty container, where they tell it nothing)."""
        features = super().extract_features(obs, features_extractor)
        return features if self.crowd is None else self._without_cells(features)

    def _without_cells(self, full: th.Tensor) -> th.Tensor:
        """The whole observation's features without the neighbourhood's columns."""
        start, stop = self.crowd["cells"]
        return th.cat([full[:, :start], full[:, stop:]], dim=1)

    def crowd_logits(self, obs: PyTorchObs, indices: th.Tensor) -> th.Tensor:
        """
        The crowd ranker's logit that each action lands the box in the slot among the boxes
        the observation shows.

        :param obs: Observation
        :param indices: 0-based bins, shape ``(batch, k, n_branches)``
        :return: Tensor of shape ``(batch, k)``
        """
        full = super().extract_features(obs, self.features_extractor)
        code, _ = self._action_code(indices, full.dtype)
        rows = full.unsqueeze(1).expand(-1, indices.shape[1], -1)
        parts = [rows, code]
        if self.crowd["value"]:
            # The critic's opinion as a given, not a path for gradients: the ranker's loss
            # must not move the critic (and no graph is recorded for it).
            with th.no_grad():
                value = self._critic(self._without_cells(full), indices)
            value = value.clamp(1e-6, 1.0 - 1e-6)
            parts.append((th.log(value) - th.log1p(-value)).unsqueeze(-1))
        if self.touch_net is not None:
            # The touch head's opinion of the cells that hold a box, as a given too: how
            # likely the toss is to meet none of them (log), and its logits for each.
            logits, boxes = self._boxed_touch(full, code)
            logits = logits.detach()
            clear = (F.logsigmoid(-logits) * boxes).sum(dim=-1, keepdim=True)
            parts.extend([clear, logits * boxes])
        return self.crowd_net(th.cat(parts, dim=2)).squeeze(-1)

    def _touch(self, features: th.Tensor, code: th.Tensor) -> th.Tensor:
        """The touch head's logits (batch, k, 16) for critic features without the cells
        (batch, f) and action codes (batch, k, a)."""
        rows = features.unsqueeze(1).expand(-1, code.shape[1], -1)
        return self.touch_net(th.cat([rows, code], dim=2))

    def _boxed_touch(self, full: th.Tensor, code: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The touch head's logits for the whole observation's features (batch, f) and action
        codes (batch, k, a), and which of their 16 columns are cells that hold a box (1/0,
        shape (batch, 1, 16))."""
        start, stop = self.crowd["cells"]
        boxes = (full[:, start:stop] > 0.5).to(full.dtype).repeat(1, 2).unsqueeze(1)
        return self._touch(self._without_cells(full), code), boxes

    def touch_logits(self, obs: PyTorchObs, indices: th.Tensor) -> th.Tensor:
        """
        The touch head's logits that each action's box reaches into a box standing in each
        of the eight cells around the target, in flight (the first eight) and on the shelf.

        :param obs: Observation
        :param indices: 0-based bins, shape ``(batch, k, n_branches)``
        :return: Tensor of shape ``(batch, k, 16)``
        """
        full = super().extract_features(obs, self.features_extractor)
        code, _ = self._action_code(indices, full.dtype)
        return self._touch(self._without_cells(full), code)

    def crowded(self, obs: PyTorchObs) -> th.Tensor:
        """Whether a box stands in one of the target's neighbouring cells, shape (batch,)."""
        start, stop = self.crowd["cells"]
        full = super().extract_features(obs, self.features_extractor)
        return (full[:, start:stop] > 0.5).any(dim=1)

    def crowd_proposals(self, obs: PyTorchObs, screen: bool = False) -> th.Tensor:
        """The landing critic's ``k`` best aimed starts, best first: (batch, k, n_branches);
        ``screen`` for the crowd stage's own (see :meth:`_values`)."""
        features = self.extract_features(obs, self.features_extractor)
        return self._best_k(*self._aimed(features, self.act_search[0], screen))

    def _best_k(self, start: th.Tensor, q: th.Tensor) -> th.Tensor:
        """The crowd ranker's ``k`` proposals among ``start`` by their values ``q``."""
        top = q.topk(min(self.crowd["k"], q.shape[1]), dim=1).indices
        return start.gather(1, top.unsqueeze(-1).expand(-1, -1, self.n_branches))

    def crowd_sample(self, obs: PyTorchObs) -> th.Tensor:
        """One of the critic's ``k`` best actions drawn uniformly per observation (the crowd
        ranker's training data): 0-based bins, shape (batch, n_branches)."""
        proposals = self.crowd_proposals(obs, screen=True)
        pick = th.randint(proposals.shape[1], (proposals.shape[0],), device=proposals.device)
        return proposals[th.arange(proposals.shape[0], device=proposals.device), pick]

    def touch_scores(self, obs: PyTorchObs, indices: th.Tensor) -> th.Tensor:
        """
        ``crowd={"pick": "touch"}``'s score of each action: the log of the critic's
        probability that it lands in the slot plus the touch head's log-probability that
        its box meets none of the cells that hold a box (in flight and on the shelf).

        :param obs: Observation
        :param indices: 0-based bins, shape ``(batch, k, n_branches)``
        :return: Tensor of shape ``(batch, k)``
        """
        full = super().extract_features(obs, self.features_extractor)
        code, _ = self._action_code(indices, full.dtype)
        logits, boxes = self._boxed_touch(full, code)
        clear = (F.logsigmoid(-logits) * boxes).sum(dim=-1)
        value = self._critic(self._without_cells(full), indices).clamp(min=1e-6)
        return th.log(value) + clear

    def _crowd_pick(self, obs: PyTorchObs, best: th.Tensor, proposals: th.Tensor) -> th.Tensor:
        """``best`` where no box is around the target, else the choice among the critic's
        ``k`` best (``proposals``) of the ranker or (``pick="touch"``) of the touch head."""
        touch = self.crowd["pick"] == "touch"
        scores = self.touch_scores(obs, proposals) if touch else self.crowd_logits(obs, proposals)
        index = scores.max(dim=1).indices
        index = index.view(-1, 1, 1).expand(-1, 1, self.n_branches)
        chosen = proposals.gather(1, index).squeeze(1)
        # The touch head learned in the main stage, the ranker only if the crowd stage ran.
        use = self.crowded(obs) if touch else self.crowded(obs) & self.crowd_ready
        best = th.where(use.unsqueeze(1), chosen, best)
        if self.crowd["playbook"] is None:
            return best
        for entry in (self.playbook_entry(obs), self.open_entry(obs)):
            best = th.where((entry >= 0).all(dim=1, keepdim=True), entry, best)
        return best

    def _book_slot(self, full: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """:func:`book_slot` over the playbook's grid."""
        return book_slot(full, *self.crowd["playbook"])

    def playbook_entry(self, obs: PyTorchObs) -> th.Tensor:
        """The playbook's action (0-based bins) for each observation's slot and number of
        boxes beside it, -1 where it has none (no box beside the slot, or with ``diagonal``
        none in any of the eight cells; a target that is not a slot centre, or no entry):
        shape (batch, n_branches)."""
        full = super().extract_features(obs, self.features_extractor)
        start, stop = self.crowd["cells"]
        sides = (full[:, [start + i for i in SIDE_CELLS]] > 0.5).sum(dim=1)
        diagonal = int(self.crowd["diagonal"])
        slot, valid = self._book_slot(full)
        entry = self.playbook[slot, (sides - 1 + diagonal).clamp(min=0)]
        boxed = sides > 0
        if diagonal:
            boxed = boxed | (full[:, start:stop] > 0.5).any(dim=1)
        valid = valid & boxed
        return th.where(valid.unsqueeze(1), entry, th.full_like(entry, -1))

    def open_entry(self, obs: PyTorchObs) -> th.Tensor:
        """The open container's entry (``crowd={"open": True}``, 0-based bins) for each
        observation's slot where none of the eight cells around it holds a box, else -1 (also
        without ``open``, for a target that is not a slot centre, or where the critic's own
        choice was kept): shape (batch, n_branches)."""
        full = super().extract_features(obs, self.features_extractor)
        if not self.crowd["open"]:
            return full.new_full((full.shape[0], self.n_branches), -1, dtype=th.int64)
        start, stop = self.crowd["cells"]
        slot, valid = self._book_slot(full)
        entry = self.open_book[slot]
        valid = valid & ~(full[:, start:stop] > 0.5).any(dim=1)
        return th.where(valid.unsqueeze(1), entry, th.full_like(entry, -1))

    def latent(self, obs: PyTorchObs) -> th.Tensor:
        """The shared torso's output."""
        return self.torso(self.extract_features(obs, self.features_extractor))

    def q_values_flat(self, obs: PyTorchObs) -> th.Tensor:
        """
        Q-values of all branches, concatenated.

        For sequential heads, head ``d`` is evaluated after the greedy choices of the heads
        before it, so the per-branch argmax of the result is the greedy action.

        :param obs: Observation
        :return: Tensor of shape ``(batch, sum(nvec))``; branch ``d`` occupies columns
            ``offsets[d]:offsets[d] + nvec[d]``.
        """
        if self.head == "critic":
            features = self.extract_features(obs, self.features_extractor)
            return self._coordinate_values(features, self._search(features, *self.act_search))
        latent = self.latent(obs)
        if self.head == "sequential":
            return self._decode(latent)
        q_values = self.heads(latent)
        if self.value_head is not None:
            q_values = dueling_aggregate(
                self.value_head(latent), q_values, self.branch_index, self.nvec
            )
        return q_values

    def _decode(self, latent: th.Tensor) -> th.Tensor:
        """Sequential heads, each after the greedy choices of those before it."""
        parts, inputs = [], latent
        for d, head in enumerate(self.heads):
            q = head(inputs)
            parts.append(q)
            if d + 1 < self.n_branches:
                inputs = th.cat([inputs, self._code(q.max(dim=1).indices, d, latent)], dim=1)
        return th.cat(parts, dim=1)

    def critic_values(self, obs: PyTorchObs, indices: th.Tensor, each: bool = False) -> th.Tensor:
        """
        The critic's ``Q(s, a)`` for given actions (the minimum over the critics).

        :param obs: Observation
        :param indices: 0-based bins of every factor, shape ``(batch, n_branches)``
        :param each: every critic's value instead of their minimum
        :return: Tensor of shape ``(batch,)``, or ``(batch, n_critics)`` with ``each``
        """
        features = self.extract_features(obs, self.features_extractor)
        return self._critic(features, indices.unsqueeze(1), each).squeeze(1)

    def critic_greedy(
        self,
        obs: PyTorchObs,
        candidates: int | None = None,
        sweeps: int | None = None,
        acting: bool = False,
    ) -> th.Tensor:
        """
        The critic's greedy action: the best sampled start, improved by coordinate ascent.

        :param obs: Observation
        :param candidates: How many of the sampled starts to try (default all)
        :param sweeps: Rounds of coordinate ascent (default the network's)
        :param acting: for a deterministic action (``search_starts`` apply)
        :return: 0-based bins, shape ``(batch, n_branches)``
        """
        features = self.extract_features(obs, self.features_extractor)
        return self._search(features, candidates, sweeps, acting, obs if acting else None)

    def _critic(
        self, features: th.Tensor, indices: th.Tensor, each: bool = False, first: bool = False
    ) -> th.Tensor:
        """Q of ``indices`` (batch, k, n_branches) for each row of ``features``: (batch, k),
        the minimum over the critics (``each``: every critic's, (batch, k, n_critics)); for a
        landing critic the mean probability of success over its members (``each``: that mean,
        (batch, k, 1)). ``first``: the first critic's alone."""
        code, prior = self._action_code(indices, features.dtype)
        rows = features.unsqueeze(1).expand(-1, indices.shape[1], -1)
        x = th.cat([rows, code], dim=2)
        outs = [self.heads(self.torso(x))] if first else self._members(x)
        if self.landing is not None:
            target = self.starts_module.target_distance(features).unsqueeze(1)
            # An ensemble: the mean of its members' probabilities.
            success = th.stack([self.success(q, target, prior) for q in outs], dim=-1).mean(-1)
            return success.unsqueeze(-1) if each else success
        q = th.cat(outs, dim=2)
        return q if each else q.min(dim=2).values

    def _members(self, x: th.Tensor) -> list[th.Tensor]:
        """Every critic's raw outputs for the same inputs, the first critic's first."""
        return [self.heads(self.torso(x)), *(critic(x) for critic in self.more_critics)]

    def _action_code(
        self, indices: th.Tensor, dtype: th.dtype
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """The critic's action input (bins scaled to [-1, 1], then the action features) and,
        for a landing critic, the features' own guess of the rest position along the plane
        (0 without one; ``None`` for the reward critic)."""
        code = 2.0 * indices.to(dtype) / (self.nvec - 1).clamp(min=1) - 1.0
        prior = None
        if self.features_module is not None:
            features = self.features_module(indices).to(dtype)
            code = th.cat([code, features], dim=-1)
            if self.landing is not None and hasattr(self.features_module, "landing_prior"):
                prior = self.features_module.landing_prior(features)
        if prior is None and self.landing is not None:
            prior = code.new_zeros(code.shape[:-1])
        # The reward critic's search and update need no prior: nothing is made for them.
        return code, prior

    def landing_outputs(
        self, obs: PyTorchObs, indices: th.Tensor, member: int = 0
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        A landing critic's raw outputs (:data:`LANDING_OUTPUTS`, or the histograms') for given
        actions.

        :param obs: Observation
        :param indices: 0-based bins, shape ``(batch, n_branches)``
        :param member: which of ``n_critics`` critics (0: the first)
        :return: outputs ``(batch, n_outputs)`` and the features' landing prior ``(batch,)``
        """
        outs, prior = self.all_landing_outputs(obs, indices)
        return outs[member], prior

    def all_landing_outputs(
        self, obs: PyTorchObs, indices: th.Tensor
    ) -> tuple[list[th.Tensor], th.Tensor]:
        """Every member's :meth:`landing_outputs`, from one pass over the features."""
        features = self.extract_features(obs, self.features_extractor)
        code, prior = self._action_code(indices, features.dtype)
        return self._members(th.cat([features, code], dim=1)), prior

    def success(self, out: th.Tensor, target: th.Tensor, prior: th.Tensor) -> th.Tensor:
        """
        A landing critic's value: the probability that the box is released, stays on the
        shelf, comes to rest within ``window`` of the target along and across the plane (the
        two errors independent; Gaussian, or histograms with a ``bin``) and rests upright in
        the slot there.

        :param out: raw outputs, shape ``(..., n_outputs)``
        :param target: the target's distance along the plane (m), broadcastable to ``out[..., 0]``
        :param prior: the landing prior (m), shape of ``out[..., 0]``
        """
        wx, wy = self.landing_window
        if self.landing_bin is not None:
            along, across = self.histogram_logits(out)
            offset = (target - prior).expand_as(prior)
            p_s = _window_mass(along, self.along_edges, offset - wx, offset + wx)
            p_y = _window_mass(
                across, self.across_edges, th.full_like(prior, -wy), th.full_like(prior, wy)
            )
        else:
            mu_s = prior + out[..., 2]
            sd_s = th.exp(0.5 * out[..., 3].clamp(*LOG_VAR_RANGE))
            mu_y = out[..., 4]
            sd_y = th.exp(0.5 * out[..., 5].clamp(*LOG_VAR_RANGE))
            p_s = _normal_cdf((target + wx - mu_s) / sd_s) - _normal_cdf(
                (target - wx - mu_s) / sd_s
            )
            p_y = _normal_cdf((wy - mu_y) / sd_y) - _normal_cdf((-wy - mu_y) / sd_y)
        return (
            th.sigmoid(out[..., 0]) * th.sigmoid(out[..., 1]) * p_s * p_y * th.sigmoid(out[..., -1])
        )

    def histogram_logits(self, out: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """A histogram landing critic's logits of the rest position along the plane (beyond
        the landing prior) and across it, each with its overflow bins."""
        return out[..., 2 : 2 + self.n_along], out[..., 2 + self.n_along : -1]

    def _aimed(
        self, features: th.Tensor, candidates: int | None, screen: bool = False
    ) -> tuple[th.Tensor, th.Tensor]:
        """The observation's aimed starts (and the anchors) and the critic's values of them:
        (batch, n, n_branches) and (batch, n); ``screen``: see :meth:`_values`."""
        start = self.starts_module(features, candidates or self.candidates)
        if self.anchors:
            start = th.cat([start, self.anchor_actions.expand(start.shape[0], -1, -1)], dim=1)
        return self._values(features, start, screen)

    def _values(
        self, features: th.Tensor, start: th.Tensor, screen: bool = False
    ) -> tuple[th.Tensor, th.Tensor]:
        """The critic's values of ``start`` (batch, n, n_branches). With ``screen`` (the
        searches of training), only the :data:`SCREEN_KEEP` starts a rough pass values most,
        with their full values: the search's choice is the full one's unless its best start
        ranks below that many in the rough pass. The rough pass is bfloat16 on a CPU fast at
        it, else an ensemble's first critic alone (a third of the work with three critics; on
        a trained O1 model it chose as the full search did for 97.5% of 200 observations,
        ``benchmarks/search_screen.py``); a single float32 critic is not screened."""
        if not screen or start.shape[1] <= SCREEN_KEEP:
            return start, self._critic(features, start)
        if FAST_BFLOAT16:
            with th.autocast("cpu", dtype=th.bfloat16):
                rough = self._critic(features, start)
        elif self.head == "critic" and len(self.more_critics) > 0:
            rough = self._critic(features, start, first=True)
        else:
            return start, self._critic(features, start)
        keep = rough.float().topk(SCREEN_KEEP, dim=1).indices
        start = start.gather(1, keep.unsqueeze(-1).expand(-1, -1, self.n_branches))
        return start, self._critic(features, start)

    def _search(
        self,
        features: th.Tensor,
        candidates: int | None = None,
        sweeps: int | None = None,
        acting: bool = True,
        obs: PyTorchObs | None = None,
    ) -> th.Tensor:
        """The critic's greedy action from its features; given the observation ``obs``, a
        crowd ranker then chooses among the same search's ``k`` best where boxes are around."""
        batch = features.shape[0]
        proposals = None
        if self.starts_module is not None and (acting or self.starts_in_training):
            start, q = self._aimed(features, candidates, screen=not acting)
            if obs is not None and self.crowd is not None:
                proposals = self._best_k(start, q)
        else:
            start = self.start_actions[: candidates or self.candidates]
            if self.anchors:
                start = th.cat([start, self.anchor_actions])
            start, q = self._values(
                features, start.unsqueeze(0).expand(batch, -1, -1), screen=not acting
            )
        index = q.max(dim=1).indices.view(-1, 1, 1).expand(-1, 1, self.n_branches)
        best = start.gather(1, index).squeeze(1)
        # th.where rather than in-place slices: the same result, and a traced graph (export)
        # keeps the batch size free.
        factor = th.arange(self.n_branches, device=best.device)
        for _ in range(self.sweeps if sweeps is None else sweeps):
            for d in range(self.n_branches):
                n = self.bins[d]
                bins = th.arange(n, device=best.device).view(1, n, 1)
                trial = th.where(factor == d, bins, best.unsqueeze(1))
                chosen = self._critic(features, trial).max(dim=1).indices
                best = th.where(factor == d, chosen.unsqueeze(1), best)
        if proposals is not None:
            best = self._crowd_pick(obs, best, proposals)
        return best

    def _coordinate_values(self, features: th.Tensor, best: th.Tensor) -> th.Tensor:
        """Q of every action that differs from ``best`` in one factor, flat: (batch, sum(nvec))."""
        factor = th.arange(self.n_branches, device=best.device)
        changed = (self.branch_index.unsqueeze(1) == factor).unsqueeze(0)  # (1, sum, n)
        bins = th.cat([th.arange(n, device=best.device) for n in self.bins])
        trial = th.where(changed, bins.view(1, -1, 1), best.unsqueeze(1))
        return self._critic(features, trial)

    def _code(self, index: th.Tensor, d: int, like: th.Tensor) -> th.Tensor:
        """Factor ``d``'s chosen bins as a sequential head's input."""
        n = self.bins[d]
        if self.prefix_code == "onehot":
            return F.one_hot(index, n).to(like.dtype)
        return (2.0 * index.to(like.dtype) / max(n - 1, 1) - 1.0).unsqueeze(1)

    def prefix_q_values(self, obs: PyTorchObs, indices: th.Tensor) -> th.Tensor:
        """
        Sequential heads evaluated after given choices (teacher forcing).

        :param obs: Observation
        :param indices: 0-based bins of every factor, shape ``(batch, n_branches)``
        :return: Tensor of shape ``(batch, sum(nvec))``: head ``d`` given ``indices[:, :d]``
        """
        latent = self.latent(obs)
        codes = [self._code(indices[:, d], d, latent) for d in range(self.n_branches - 1)]
        inputs = th.cat([latent, *codes], dim=1)
        width = self.latent_dim + self.code_width
        return th.cat(
            [head(inputs[:, : int(width[d])]) for d, head in enumerate(self.heads)], dim=1
        )

    def pad(self, q_flat: th.Tensor) -> th.Tensor:
        """
        Reshape concatenated branch Q-values into a padded grid.

        :param q_flat: Tensor of shape ``(batch, sum(nvec))``
        :return: Tensor of shape ``(batch, n_branches, max(nvec))``, padded with ``-inf``
        """
        filler = q_flat.new_full((q_flat.shape[0], 1), -th.inf)
        padded = th.cat([q_flat, filler], dim=1).index_select(1, self.pad_index)
        return padded.view(-1, self.n_branches, self.max_actions)

    def greedy_indices(self, q_flat: th.Tensor) -> th.Tensor:
        """
        Per-branch argmax, as 0-based indices within each branch.

        :param q_flat: Tensor of shape ``(batch, sum(nvec))``
        :return: Tensor of shape ``(batch, n_branches)``
        """
        # max().indices rather than argmax(): same result, about twice as fast on CPU here.
        return self.pad(q_flat).max(dim=2).indices

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        """
        Predict the per-branch Q-values.

        :param obs: Observation
        :return: Tensor of shape ``(batch, n_branches, max(nvec))``; entry ``[b, d, a]`` is
            ``Q_d(s_b, a)`` and entries with ``a >= nvec[d]`` are ``-inf``.
        """
        return self.pad(self.q_values_flat(obs))

    def _more_starts(self, act_candidates: int | None) -> th.Tensor:
        """The starts beyond the training search's ``candidates`` for ``act_candidates``: a
        draw of their own, so that the training search's starts stay what they were."""
        more = max((act_candidates or 0) - self.candidates, 0)
        gen = th.Generator().manual_seed(1)
        return th.stack([th.randint(n, (more,), generator=gen) for n in self.bins], dim=1)

    def set_act_search(self, candidates: int | None, sweeps: int | None) -> None:
        """Change the deterministic search (``act_candidates``, ``act_sweeps``) of a built or
        loaded critic; the training search is left as it is."""
        if self.head != "critic":
            raise UsageError(f"a search for acting needs head='critic', not {self.head!r}")
        if (candidates is not None and candidates < 1) or (sweeps is not None and sweeps < 0):
            raise UsageError(f"act_candidates={candidates}, act_sweeps={sweeps}: need >= 1, >= 0")
        self.act_candidates, self.act_sweeps = candidates, sweeps
        first = self.start_actions[: self.candidates]
        more = self._more_starts(candidates).to(first.device)
        self.start_actions = th.cat([first, more])

    @property
    def act_search(self) -> tuple[int, int]:
        """Starts and sweeps of the critic's search when acting deterministically."""
        candidates = self.act_candidates if self.act_candidates is not None else self.candidates
        return candidates, self.act_sweeps if self.act_sweeps is not None else self.sweeps

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        if self.head == "critic":
            search = self.act_search if deterministic else (None, None)
            return self.critic_greedy(observation, *search, deterministic) + self.action_start
        return self.greedy_indices(self.q_values_flat(observation)) + self.action_start

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                features_dim=self.features_dim,
                activation_fn=self.activation_fn,
                dueling=self.dueling,
                features_extractor=self.features_extractor,
                head=self.head,
                head_arch=self.head_arch,
                prefix_code=self.prefix_code,
                candidates=self.candidates,
                sweeps=self.sweeps,
                n_critics=self.n_critics,
                anchors=self.anchors,
                action_features=self.action_features,
                act_candidates=self.act_candidates,
                act_sweeps=self.act_sweeps,
                search_starts=self.search_starts,
                starts_in_training=self.starts_in_training,
                landing=self.landing,
                crowd=self.crowd,
            )
        )
        return data


class BranchingDQNPolicy(DQNPolicy):
    """
    SB3's ``DQNPolicy`` with a :class:`BranchingQNetwork` (and its target network).

    Only the Q-network and the constructor parameters differ from SB3's (as SB3's own
    ``CnnPolicy`` differs only in its features extractor).

    :param observation_space: Observation space
    :param action_space: Action space (``MultiDiscrete`` with a 1-D ``nvec``)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: Hidden layer sizes of the shared torso (default ``[256, 256]``)
    :param activation_fn: Activation function
    :param dueling: Whether to use the dueling aggregation ``Q_d = V + A_d - mean(A_d)``
    :param features_extractor_class: Features extractor to use.
    :param features_extractor_kwargs: Keyword arguments
        to pass to the features extractor.
    :param normalize_images: Whether to normalize images or not,
         dividing by 255.0 (True by default)
    :param optimizer_class: The optimizer to use,
        ``th.optim.Adam`` by default
    :param optimizer_kwargs: Additional keyword arguments,
        excluding the learning rate, to pass to the optimizer (default for Adam:
        ``fused=True``, the same update in one kernel; with the stacked ensemble loss a
        gradient step of the default landing critic costs 0.70x, ``benchmarks/learner_cost.py``)
    :param head: ``"branching"``, ``"sequential"`` or ``"critic"``, see
        :class:`BranchingQNetwork`
    :param head_arch: Hidden layer sizes of each sequential head (default ``[128]``)
    :param prefix_code: ``"onehot"`` or ``"value"``, see :class:`BranchingQNetwork`
    :param candidates: Sampled starts of the critic's greedy search
    :param sweeps: Rounds of coordinate ascent of the critic's greedy search
    :param n_critics: Critics whose minimum the search maximises, see :class:`BranchingQNetwork`
    :param anchors: Search starts refreshed from the replay buffer, see
        :class:`BranchingQNetwork`
    :param action_features: Features of the action the critic also takes, see
        :class:`BranchingQNetwork`
    :param act_candidates: Search starts when acting deterministically, see
        :class:`BranchingQNetwork`
    :param act_sweeps: Search sweeps when acting deterministically
    :param search_starts: Search starts from the observation, see :class:`BranchingQNetwork`
    :param starts_in_training: ``search_starts`` in training's search too
    :param landing: a landing critic, see :class:`BranchingQNetwork`
    :param crowd: a crowd ranker for the landing critic, see :class:`BranchingQNetwork`
    """

    q_net: BranchingQNetwork
    q_net_target: BranchingQNetwork

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.MultiDiscrete,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        dueling: bool = False,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        head: str = "branching",
        head_arch: list[int] | None = None,
        prefix_code: str = "onehot",
        candidates: int = 2048,
        sweeps: int = 2,
        n_critics: int = 1,
        anchors: int = 0,
        action_features: str | None = None,
        act_candidates: int | None = None,
        act_sweeps: int | None = None,
        search_starts: dict[str, Any] | None = None,
        starts_in_training: bool = False,
        landing: dict[str, Any] | None = None,
        crowd: dict[str, Any] | None = None,
    ) -> None:
        check_multidiscrete(action_space, type(self).__name__)
        # Set before DQNPolicy.__init__, which builds the networks through make_q_net.
        self.branch_args = {
            "dueling": dueling,
            "head": head,
            "head_arch": head_arch,
            "prefix_code": prefix_code,
            "candidates": candidates,
            "sweeps": sweeps,
            "n_critics": n_critics,
            "anchors": anchors,
            "action_features": action_features,
            "act_candidates": act_candidates,
            "act_sweeps": act_sweeps,
            "search_starts": search_starts,
            "starts_in_training": starts_in_training,
            "landing": landing,
            "crowd": crowd,
        }
        if optimizer_kwargs is None and optimizer_class is th.optim.Adam:
            optimizer_kwargs = {"fused": True}
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=[256, 256] if net_arch is None else net_arch,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )

    @property
    def dueling(self) -> bool:
        return bool(self.branch_args["dueling"])

    def make_q_net(self) -> BranchingQNetwork:
        # Separate features extractors, otherwise online and target nets would share weights.
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return BranchingQNetwork(**net_args, **self.branch_args).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), **self.branch_args}


MlpPolicy = BranchingDQNPolicy
