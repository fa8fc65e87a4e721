"""The reproduction report: our tables and figures beside the paper's, from a report folder.

``sb3-toss reproduce`` fills ``<out>/seed<k>/`` with each seed's runs and CSVs; this module
aggregates them over the seeds (mean, and min-max as the spread) and writes
``report.html`` (self-contained: figures embedded) and ``report.md`` (figures beside it in
``figures/``). Every number in the tables comes from those CSVs.
"""

from __future__ import annotations

import base64
import html
import importlib.metadata
import os
import platform
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_toss.commands.reproduce import OWN_RANKING, PAPER_RANKING

ROWS, COLS = 4, 5
#: The paper's arrangement results (success %, completion time s) for P3, P6, P9
PAPER_ARRANGEMENT = {"P3": (88.0, 112.0), "P6": (86.0, 80.0), "P9": (68.0, 76.0)}
PAPER_CHOICE = "P6"
#: The arrangement's CSV per ranking of the C-patterns: the seed's own Table I (as the
#: determinator ranks them), and the paper's (its P3, P6 and P9 toss the paper's patterns)
ARRANGEMENTS = {"our Table I": OWN_RANKING, "the paper's Table I": PAPER_RANKING}


def slot_accuracy(models: dict[str, Path], per_slot: int, seed: int) -> pd.DataFrame:
    """:func:`sb3_toss.accuracy.slot_accuracy` for each trained object's model, one table."""
    from sb3_toss.accuracy import slot_accuracy as per_object
    from sb3_toss.models import load_toss_model

    frames = []
    for name, path in models.items():
        model = load_toss_model(path)
        kwargs = {"object_name": name, "paper_state": model.observation_space.shape == (4,)}
        frames.append(per_object(model, kwargs, per_slot, seed).assign(object=name))
    return pd.concat(frames)[["object", "row", "col", "tosses", "in_slot"]]


# --------------------------------------------------------------------------- aggregation


def _seed_frames(out: Path, n_seeds: int, name: str) -> list[pd.DataFrame]:
    frames = []
    for seed in range(n_seeds):
        frame = pd.read_csv(out / f"seed{seed}" / name)
        frames.append(frame.assign(seed=seed))
    return frames


def _spread(frame: pd.DataFrame, keys: list[str], value: str) -> pd.DataFrame:
    """Mean, min and max of ``value`` over the seeds, per ``keys``."""
    grouped = frame.groupby(keys, sort=False, dropna=False)[value]  # keep "paper" = NaN
    return pd.DataFrame(
        {"mean": grouped.mean(), "min": grouped.min(), "max": grouped.max()}
    ).reset_index()


def tables(out: str | Path, objects: Sequence[str], n_seeds: int) -> dict[str, Any]:
    """Every table of the report, aggregated over the seeds."""
    from sb3_toss.patterns import spearman

    out = Path(out)
    result: dict[str, Any] = {}

    t1 = pd.concat(_seed_frames(out, n_seeds, "table1.csv"))
    table1 = _spread(t1, ["pattern", "paper"], "rate")
    table1["difference"] = table1["mean"] - table1["paper"]
    result["table1"] = table1
    both = table1.dropna(subset=["paper"])
    result["spearman"] = spearman(both["mean"].to_list(), both["paper"].to_list())

    ev = pd.concat(_seed_frames(out, n_seeds, "evaluate.csv"))
    parts = [_spread(ev, ["policy"], v).add_prefix(f"{v} ") for v in ("f1", "f2", "f1+f2")]
    fig5b = pd.concat(parts, axis=1).rename(columns={"f1 policy": "policy"})
    fig5b = fig5b.drop(columns=[c for c in fig5b if c.endswith(" policy")])
    result["fig5b"] = fig5b
    result["chosen"] = str(fig5b.loc[fig5b["f1+f2 mean"].idxmax(), "policy"])
    result["chosen_per_seed"] = ev.loc[ev["best"].astype(bool), "policy"].to_list()

    parts = []
    for ranking, name in ARRANGEMENTS.items():
        # Each seed's mean over its trials first: a range is over the seeds, as elsewhere.
        ar = pd.concat(_seed_frames(out, n_seeds, name))
        ar = ar.groupby(["seed", "policy"], sort=False)[["success_rate", "completion_time"]]
        ar = ar.mean().reset_index()
        part = _spread(ar, ["policy"], "success_rate")
        times = _spread(ar, ["policy"], "completion_time")
        part = part.merge(times, on="policy", suffixes=(" success", " time"))
        parts.append(part.assign(ranking=ranking))
    arrangement = pd.concat(parts, ignore_index=True)
    arrangement["paper success"] = [PAPER_ARRANGEMENT[p][0] for p in arrangement["policy"]]
    arrangement["paper time"] = [PAPER_ARRANGEMENT[p][1] for p in arrangement["policy"]]
    result["arrangement"] = arrangement

    t2 = pd.concat(_seed_frames(out, n_seeds, "table2.csv"))
    table2 = _spread(t2, ["pattern", "object", "model", "paper"], "rate")
    table2["difference"] = table2["mean"] - table2["paper"]
    result["table2"] = table2

    acc = pd.concat(_seed_frames(out, n_seeds, "accuracy.csv"))
    acc["rate"] = 100.0 * acc["in_slot"] / acc["tosses"]
    result["accuracy"] = _spread(acc, ["object", "row", "col"], "rate")

    curves = {}
    for obj in objects:
        per_seed = []
        for seed in range(n_seeds):
            log = pd.read_csv(out / f"seed{seed}" / "runs" / obj / "rewards.csv")
            main = log[log["stage"] == "main"]
            totals = main.groupby(["env", "episode"]).agg(
                total=("reward", "sum"), end=("timestep", "max")
            )
            per_seed.append(totals.sort_values("end")["total"].to_numpy())
        n = min(len(t) for t in per_seed)
        curves[obj] = np.stack([t[:n] for t in per_seed])
    result["curves"] = curves
    return result


# --------------------------------------------------------------------------- figures


def _figures(data: dict[str, Any], folder: Path, objects: Sequence[str]) -> dict[str, Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    paths = {}

    fig, axes = plt.subplots(1, len(objects), figsize=(4.2 * len(objects), 3.2), squeeze=False)
    for ax, obj in zip(axes[0], objects, strict=True):
        totals = data["curves"][obj]
        w = max(1, min(50, totals.shape[1]))
        smooth = np.stack([pd.Series(t).rolling(w, min_periods=1).mean() for t in totals])
        x = np.arange(1, totals.shape[1] + 1)
        ax.plot(x, totals.mean(axis=0), color="tab:blue", lw=0.7, label="total reward")
        ax.fill_between(x, smooth.min(axis=0), smooth.max(axis=0), color="tab:orange", alpha=0.3)
        ax.plot(x, smooth.mean(axis=0), color="tab:orange", lw=2, label=f"mean of {w}")
        ax.set_title(f"{obj}")
        ax.set_xlabel("episode")
        ax.set_ylabel("total reward per episode")
        ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    paths["fig5a"] = folder / "fig5a.png"
    fig.savefig(paths["fig5a"], dpi=100)
    plt.close(fig)

    fig5b = data["fig5b"]
    fig, ax = plt.subplots(figsize=(7.0, 3.4))
    x = np.arange(len(fig5b))
    for shift, name, color in ((-0.2, "f1", "tab:blue"), (0.2, "f2", "tab:orange")):
        mean = fig5b[f"{name} mean"].to_numpy()
        err = [mean - fig5b[f"{name} min"], fig5b[f"{name} max"] - mean]
        ax.bar(x + shift, mean, 0.4, yerr=err, color=color, label=name, capsize=2)
    ax.plot(x, fig5b["f1+f2 mean"], "k.-", label="f1 + f2")
    chosen = int(np.flatnonzero(fig5b["policy"] == data["chosen"])[0])
    ax.axvline(chosen, color="red", lw=2, label=f"chosen: {data['chosen']}")
    ax.set_xticks(x, fig5b["policy"])
    ax.set_ylim(0, 2.05)
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    paths["fig5b"] = folder / "fig5b.png"
    fig.savefig(paths["fig5b"], dpi=100)
    plt.close(fig)

    acc = data["accuracy"]
    fig, axes = plt.subplots(1, len(objects), figsize=(3.6 * len(objects), 3.0), squeeze=False)
    for ax, obj in zip(axes[0], objects, strict=True):
        grid = np.full((ROWS, COLS), np.nan)
        labels = {}
        for row in acc[acc["object"] == obj].itertuples():
            grid[row.row, row.col] = row.mean
            spread = f"\n{row.min:.0f}-{row.max:.0f}" if row.min != row.max else ""
            labels[(row.row, row.col)] = f"{row.mean:.0f}{spread}"
        image = ax.imshow(grid, vmin=0, vmax=100, cmap="viridis", origin="lower")
        for (r, c), text in labels.items():
            ax.text(c, r, text, ha="center", va="center", color="w", fontsize=7)
        ax.set_title(f"{obj}: in slot [%]")
        ax.set_xlabel("column")
        ax.set_ylabel("row (0 nearest the arm)")
    fig.colorbar(image, ax=axes[0].tolist(), shrink=0.8)
    paths["accuracy"] = folder / "accuracy.png"
    fig.savefig(paths["accuracy"], dpi=100)
    plt.close(fig)
    return paths


# --------------------------------------------------------------------------- the report


def _num(value: Any, digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return "-"
    return f"{float(value):.{digits}f}"


def _with_range(mean: float, low: float, high: float, n_seeds: int, digits: int = 1) -> str:
    if n_seeds == 1:
        return _num(mean, digits)
    return f"{_num(mean, digits)} [{_num(low, digits)}-{_num(high, digits)}]"


def _versus_paper(row: Any, n_seeds: int) -> list[str]:
    """Ours (with its range), the paper's and the difference, in percent."""
    ours = _with_range(row.mean, row.min, row.max, n_seeds, 0)
    return [ours, _num(row.paper, 0), _num(row.difference, 0)]


def _markdown(columns: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _html_table(columns: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in row) + "</tr>" for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _versions() -> str:
    names = ("sb3-toss", "stable-baselines3", "gymnasium", "torch", "pybullet", "optuna")
    found = []
    for name in names:
        try:
            found.append(f"{name} {importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            found.append(f"{name} (not installed)")
    return f"Python {platform.python_version()}; " + ", ".join(found)


def build_report(
    out: str | Path,
    objects: Sequence[str],
    n_seeds: int,
    quick: bool,
    budget: Any,
    seconds: float,
    commands: Sequence[str] = (),
) -> tuple[Path, Path]:
    """Write ``report.html`` and ``report.md`` into ``out``; return their paths."""
    out = Path(out)
    data = tables(out, objects, n_seeds)
    figures = _figures(data, out / "figures", objects)
    label = "QUICK (small budgets: not comparable with the paper)" if quick else "full"
    seeds = f"{n_seeds} training seed(s) (0-{n_seeds - 1}); a range is [min-max] over them"

    sections: list[tuple[str, str, list[tuple[list[str], list[list[str]]]], str | None]] = []

    t1 = data["table1"]
    rows = [[r.pattern, *_versus_paper(r, n_seeds)] for r in t1.itertuples()]
    sections.append(
        (
            "Table I: PT success per C-pattern",
            f"{objects[0]}, {budget.trials} tosses per C-pattern. Spearman rank correlation "
            f"with the paper: **{_num(data['spearman'], 2)}** (the paper's goal: 0.8).",
            [(["C-pattern", "ours [%]", "paper [%]", "difference"], rows)],
            None,
        )
    )

    f = data["fig5b"]
    rows = [
        [
            r["policy"],
            _with_range(r["f1 mean"], r["f1 min"], r["f1 max"], n_seeds, 3),
            _with_range(r["f2 mean"], r["f2 min"], r["f2 max"], n_seeds, 3),
            _with_range(r["f1+f2 mean"], r["f1+f2 min"], r["f1+f2 max"], n_seeds, 3),
        ]
        for _, r in f.iterrows()
    ]
    sections.append(
        (
            "Fig. 5b: f1, f2 and f1 + f2 per policy pattern",
            f"48 environments, {budget.eval_seeds} repetition(s), ranking from our Table I. "
            f"Chosen: **{data['chosen']}** (per seed: {', '.join(data['chosen_per_seed'])}); "
            f"the paper chose {PAPER_CHOICE}.",
            [(["policy", "f1", "f2", "f1 + f2"], rows)],
            "fig5b",
        )
    )

    a = data["arrangement"]
    rows = [
        [
            r["ranking"],
            r["policy"],
            _with_range(r["mean success"], r["min success"], r["max success"], n_seeds, 0),
            _num(r["paper success"], 0),
            _with_range(r["mean time"], r["min time"], r["max time"], n_seeds, 1),
            _num(r["paper time"], 0),
        ]
        for _, r in a.iterrows()
    ]
    sections.append(
        (
            "Arrangement: P3, P6, P9",
            f"8 boxes of {objects[0]} after 12 preplaced, {budget.arrange_trials} trial(s) per "
            "policy; our time is simulated motion time, the paper's a real robot's. P_k tosses "
            "the C-patterns of the first k ranks: ranked by our own Table I, as the "
            "determinator ranks them, or by the paper's, whose P3, P6 and P9 toss the "
            "paper's patterns.",
            [(["ranking", "policy", "success [%]", "paper [%]", "time [s]", "paper [s]"], rows)],
            None,
        )
    )

    t2 = data["table2"]
    rows = [[r.pattern, r.object, r.model, *_versus_paper(r, n_seeds)] for r in t2.itertuples()]
    sections.append(
        (
            "Table II: PT success per object",
            "Unknown objects (U1-U3) are tossed by the nearest trained object's model.",
            [(["C-pattern", "object", "model", "ours [%]", "paper [%]", "difference"], rows)],
            None,
        )
    )

    acc = data["accuracy"]
    rows = []
    for obj in objects:
        part = acc[acc["object"] == obj]
        per_row = part.groupby("row")["mean"].mean()
        rows.append(
            [obj, _num(part["mean"].mean(), 1)] + [_num(per_row.get(r)) for r in range(ROWS)]
        )
    sections.append(
        (
            "Toss accuracy per slot",
            f"{budget.per_slot} greedy tosses per slot with no neighbouring boxes.",
            [(["object", "all slots [%]"] + [f"row {r} [%]" for r in range(ROWS)], rows)],
            "accuracy",
        )
    )

    differences = [
        f"Table I's rank correlation is {_num(data['spearman'], 2)} (paper's goal 0.8).",
        f"The determinator chose {data['chosen']} where the paper chose {PAPER_CHOICE}.",
    ]
    p6 = a[a["policy"] == "P6"].set_index("ranking")["mean success"]
    if len(p6):
        differences.append(
            "P6 arranged "
            + " and ".join(f"{_num(float(v), 0)}% of boxes ranked by {k}" for k, v in p6.items())
            + " (paper 86%)."
        )
    differences += [
        "Our tosser lands fewer boxes in their slots than the paper's (the README's "
        "'What falls short'); Table I, Fig. 5b and Table II follow from it.",
        "A toss or placement succeeds only if the box rests upright in its slot and no box "
        "already in the container moved by more than its slot's clearance (6 mm).",
        "Times are simulated motion time, not a real robot's.",
    ]
    if quick:
        differences.insert(0, "This is a QUICK report: budgets far below the paper's.")

    md = [
        "# sb3-toss: the paper reproduced",
        "",
        f"- Run: {label}; {seeds}.",
        f"- Wall time of the last `sb3-toss reproduce` call: {seconds / 60:.1f} min.",
        f"- Versions: {_versions()}.",
        f"- Machine: {platform.platform()}, {os.cpu_count()} CPU(s).",
        "",
        "## Fig. 5a: reward curves",
        "",
        "Total reward per main-stage episode (blue, mean over seeds) and its moving mean "
        "(orange; the band is its range over the seeds).",
        "",
        f"![Fig. 5a]({figures['fig5a'].relative_to(out)})",
        "",
    ]
    body = [
        "<h1>sb3-toss: the paper reproduced</h1>",
        f"<ul><li>Run: {html.escape(label)}; {html.escape(seeds)}.</li>",
        f"<li>Wall time of the last call: {seconds / 60:.1f} min.</li>",
        f"<li>Versions: {html.escape(_versions())}.</li>",
        f"<li>Machine: {html.escape(platform.platform())}, {os.cpu_count()} CPU(s).</li></ul>",
        "<h2>Fig. 5a: reward curves</h2>",
        "<p>Total reward per main-stage episode (mean over seeds) and its moving mean (the "
        "band: its range over the seeds).</p>",
        _img(figures["fig5a"]),
    ]
    for title, text, blocks, figure in sections:
        md += [f"## {title}", "", text, ""]
        body += [f"<h2>{html.escape(title)}</h2>", f"<p>{_bold(html.escape(text))}</p>"]
        for columns, rows in blocks:
            md += [_markdown(columns, rows), ""]
            body.append(_html_table(columns, rows))
        if figure:
            md += [f"![{title}]({figures[figure].relative_to(out)})", ""]
            body.append(_img(figures[figure]))
    md += ["## Where we differ from the paper, and why", ""]
    md += [f"- {d}" for d in differences] + [""]
    body.append("<h2>Where we differ from the paper, and why</h2><ul>")
    body += [f"<li>{_bold(html.escape(d))}</li>" for d in differences] + ["</ul>"]
    if commands:
        md += ["## Commands", "", "```bash", *commands, "```", ""]
        body.append("<h2>Commands</h2><pre>" + html.escape("\n".join(commands)) + "</pre>")

    md_path, html_path = out / "report.md", out / "report.html"
    md_path.write_text("\n".join(md))
    style = (
        "body{font-family:sans-serif;max-width:1000px;margin:2em auto}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
        "padding:2px 8px;text-align:right}img{max-width:100%}"
        # The commands are long lines: wrapped, the page stays as wide as the window.
        "pre{white-space:pre-wrap;overflow-wrap:anywhere}"
    )
    html_path.write_text(
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>sb3-toss report</title>"
        f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n"
    )
    return html_path, md_path


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return f"<img alt='{html.escape(path.stem)}' src='data:image/png;base64,{data}'>"


def _bold(text: str) -> str:
    """Markdown's **bold** in HTML text."""
    parts = text.split("**")
    return "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))
