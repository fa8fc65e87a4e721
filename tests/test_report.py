"""The reproduction report: every section present, every number read back from the CSVs it
came from, figures embedded; ``sb3-toss reproduce`` end to end on a tiny budget (slow)."""

from __future__ import annotations

import base64
import io
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sb3_toss.commands.reproduce import Budget
from sb3_toss.patterns import ALL_CPATTERNS, paper_table, spearman
from sb3_toss.report import build_report

OBJECTS = ["O1", "O2"]
SECTIONS = [
    "Fig. 5a: reward curves",
    "Table I: PT success per C-pattern",
    "Fig. 5b: f1, f2 and f1 + f2 per policy pattern",
    "Arrangement: P3, P6, P9",
    "Table II: PT success per object",
    "Toss accuracy per slot",
    "Where we differ from the paper, and why",
]


def fake_seed(root: Path, rng: np.random.Generator) -> None:
    """One seed's CSVs in the formats the subcommands write, with random numbers."""
    root.mkdir(parents=True)
    paper = paper_table()
    pd.DataFrame(
        {
            "pattern": [p.name for p in ALL_CPATTERNS],
            "n_contacts": [p.n_contacts for p in ALL_CPATTERNS],
            "n_fixed": [p.n_fixed for p in ALL_CPATTERNS],
            "rate": rng.integers(0, 11, len(ALL_CPATTERNS)) * 10.0,
            "paper": [paper[p] for p in ALL_CPATTERNS],
            "trials": 10,
        }
    ).to_csv(root / "table1.csv", index=False)
    f1, f2 = rng.uniform(0, 1, 10), rng.uniform(0, 1, 10)
    best = np.argmax(f1 + f2)
    pd.DataFrame(
        {
            "policy": [f"P{i}" for i in range(10)],
            "f1": f1,
            "f2": f2,
            "f1+f2": f1 + f2,
            "tossed": "",
            "best": np.arange(10) == best,
        }
    ).to_csv(root / "evaluate.csv", index=False)
    for name in ("arrange_own.csv", "arrange.csv"):  # our ranking, the paper's
        pd.DataFrame(
            [
                {"policy": p, "trial": t, "success_rate": rng.integers(0, 9) * 12.5,
                 "completion_time": rng.uniform(20, 60), "n_pt": 3}
                for p in ("P3", "P6", "P9") for t in range(2)
            ]
        ).to_csv(root / name, index=False)  # fmt: skip
    pd.DataFrame(
        [
            {"pattern": p, "object": o, "model": m, "rate": rng.integers(0, 11) * 10.0,
             "paper": 90.0, "trials": 10}
            for p in ("C4F2M2", "C3F1M2") for o, m in (("O1", "O1"), ("U1", "O1"))
        ]
    ).to_csv(root / "table2.csv", index=False)  # fmt: skip
    pd.DataFrame(
        [
            {"object": o, "row": r, "col": c, "tosses": 4, "in_slot": rng.integers(0, 5)}
            for o in OBJECTS for r in range(4) for c in range(5)
        ]
    ).to_csv(root / "accuracy.csv", index=False)  # fmt: skip
    for obj in OBJECTS:
        run = root / "runs" / obj
        run.mkdir(parents=True)
        pd.DataFrame(
            {
                "stage": "main",
                "timestep": np.arange(1, 61),
                "env": 0,
                "episode": np.arange(60) // 10,
                "reward": rng.normal(1.0, 1.0, 60),
            }
        ).to_csv(run / "rewards.csv", index=False)


def markdown_tables(text: str) -> dict[str, list[list[str]]]:
    """Section title -> the rows of the first table in it (header first)."""
    out = {}
    for block in text.split("\n## ")[1:]:
        title, _, body = block.partition("\n")
        rows = [
            [cell.strip() for cell in line.strip().strip("|").split("|")]
            for line in body.splitlines()
            if line.startswith("|") and not line.startswith("|---")
        ]
        if rows:
            out[title.strip()] = rows
    return out


def spread(values: pd.Series, digits: int) -> str:
    return f"{values.mean():.{digits}f} [{values.min():.{digits}f}-{values.max():.{digits}f}]"


class Images(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.sources: list[str] = []

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.sources.append(dict(attrs)["src"])


@pytest.fixture
def report(tmp_path):
    rng = np.random.default_rng(0)
    for seed in range(2):
        fake_seed(tmp_path / f"seed{seed}", rng)
    budget = Budget(episodes=6, trials=10, eval_seeds=1, arrange_trials=2, per_slot=4)
    html_path, md_path = build_report(tmp_path, OBJECTS, 2, True, budget, 12.0, ["sb3-toss x"])
    return tmp_path, html_path.read_text(), md_path.read_text()


def test_every_section_is_present_and_labelled_quick(report):
    _, html_text, md = report
    for title in SECTIONS:
        assert f"## {title}" in md and f"<h2>{title}</h2>" in html_text
    assert "QUICK" in md and "QUICK" in html_text
    assert "2 training seed(s)" in md and "stable-baselines3" in md and "CPU(s)" in md


def test_every_number_comes_from_the_csvs(report):
    root, _, md = report
    tables = markdown_tables(md)
    seeds = [root / "seed0", root / "seed1"]

    def both(name):
        return pd.concat([pd.read_csv(s / name) for s in seeds])

    t1 = both("table1.csv")
    rows = tables["Table I: PT success per C-pattern"][1:]
    assert [r[0] for r in rows] == [p.name for p in ALL_CPATTERNS]
    means = []
    for row in rows:
        rates = t1.loc[t1["pattern"] == row[0], "rate"]
        assert row[1] == spread(rates, 0)
        means.append(rates.mean())
    paper = [paper_table()[p] for p in ALL_CPATTERNS]
    keep = [i for i, v in enumerate(paper) if v is not None and not np.isnan(v)]
    rho = spearman([means[i] for i in keep], [paper[i] for i in keep])
    assert f"the paper: **{rho:.2f}**" in md

    ev = both("evaluate.csv")
    for row in tables["Fig. 5b: f1, f2 and f1 + f2 per policy pattern"][1:]:
        part = ev[ev["policy"] == row[0]]
        assert row[1:] == [spread(part[c], 3) for c in ("f1", "f2", "f1+f2")]
    chosen = ev.groupby("policy")["f1+f2"].mean().idxmax()
    assert f"Chosen: **{chosen}**" in md

    def per_seed(name):  # each seed's mean over its trials: ranges are over the seeds
        frames = [pd.read_csv(s / name).groupby("policy").mean().reset_index() for s in seeds]
        return pd.concat(frames)

    rankings = {
        "our Table I": per_seed("arrange_own.csv"),
        "the paper's Table I": per_seed("arrange.csv"),
    }
    rows = tables["Arrangement: P3, P6, P9"][1:]
    assert [(r[0], r[1]) for r in rows] == [(k, p) for k in rankings for p in ("P3", "P6", "P9")]
    for row in rows:
        ar = rankings[row[0]]
        part = ar[ar["policy"] == row[1]]
        assert row[2] == spread(part["success_rate"], 0)
        assert row[4] == spread(part["completion_time"], 1)
    for ranking, ar in rankings.items():
        p6 = ar.loc[ar["policy"] == "P6", "success_rate"].mean()
        assert f"{p6:.0f}% of boxes ranked by {ranking}" in md

    t2 = both("table2.csv")
    for row in tables["Table II: PT success per object"][1:]:
        part = t2[(t2["pattern"] == row[0]) & (t2["object"] == row[1])]
        assert row[3] == spread(part["rate"], 0) and row[4] == "90"

    acc = both("accuracy.csv")
    acc["rate"] = 100.0 * acc["in_slot"] / acc["tosses"]
    for row in tables["Toss accuracy per slot"][1:]:
        part = acc[acc["object"] == row[0]]
        assert row[1] == f"{part['rate'].mean():.1f}"
        by_row = part.groupby("row")["rate"].mean()
        assert row[2:] == [f"{by_row[r]:.1f}" for r in range(4)]


def test_the_html_embeds_every_figure(report):
    _, html_text, _ = report
    parser = Images()
    parser.feed(html_text)
    assert len(parser.sources) == 3  # Fig. 5a, Fig. 5b, the accuracy heat map
    for src in parser.sources:
        prefix, _, data = src.partition(",")
        assert prefix == "data:image/png;base64"
        assert base64.b64decode(data)[:8] == b"\x89PNG\r\n\x1a\n"
    assert not re.search(r"src='(?!data:)", html_text)  # nothing to fetch


def test_a_training_stage_is_finished_only_when_its_run_is(tmp_path):
    """``model.zip`` is written at the main stage's end as well: a run stopped in its crowd
    stage is resumed, not taken as done."""
    import json

    from sb3_toss.commands.reproduce import Stage

    run = tmp_path / "runs" / "O1"
    stage = Stage("train O1 seed 0", run / "model.zip", ("train", "--object", "O1"))
    table = Stage("Fig. 5b seed 0", tmp_path / "evaluate.csv", ("evaluate",))
    assert not stage.finished and not table.finished
    (run / "checkpoint").mkdir(parents=True)
    (run / "model.zip").write_bytes(b"the main stage's model")
    state = {"stage": "crowd", "timesteps": 0, "model": None, "replay_buffer": None}
    (run / "checkpoint" / "state.json").write_text(json.dumps({**state, "finished": False}))
    assert not stage.finished
    (run / "checkpoint" / "state.json").write_text(json.dumps({**state, "finished": True}))
    assert stage.finished
    (tmp_path / "evaluate.csv").write_text("policy\n")
    assert table.finished


@pytest.mark.slow
def test_reproduce_end_to_end_and_resumes(tmp_path, run_cli, monkeypatch):
    from sb3_toss.commands import reproduce

    tiny = Budget(episodes=2, trials=1, eval_seeds=1, arrange_trials=1, per_slot=1)
    monkeypatch.setattr(reproduce, "QUICK", tiny)
    monkeypatch.chdir(tmp_path)
    result = run_cli("reproduce", "--quick", "--out", "r", "--no-progress")
    assert result.returncode == 0, result.stderr
    md = (tmp_path / "r" / "report.md").read_text()
    for title in SECTIONS:
        assert f"## {title}" in md
    # A finished stage is kept; a missing one is redone.
    model = tmp_path / "r" / "seed0" / "runs" / "O1" / "model.zip"
    stamp = model.stat().st_mtime_ns
    (tmp_path / "r" / "seed0" / "evaluate.csv").unlink()
    result = run_cli("reproduce", "--quick", "--out", "r", "--no-progress")
    assert result.returncode == 0, result.stderr
    assert model.stat().st_mtime_ns == stamp
    assert (tmp_path / "r" / "seed0" / "evaluate.csv").exists()


# The browser: the report as a reader sees it (skipped where no Chromium is installed; CI
# installs Debian's).
def _chromium_or_skip():
    pytest.importorskip("playwright.sync_api", reason="the browser extra is not installed")
    from sb3_toss.browser import find_chromium
    from sb3_toss.errors import UsageError

    try:
        find_chromium()
    except UsageError as exc:
        pytest.skip(str(exc))


def test_the_report_opens_in_chromium_with_every_image(report):
    _chromium_or_skip()
    from PIL import Image

    from sb3_toss.browser import check_page

    root, _, _ = report
    shot = root / "screenshot.png"
    check = check_page(root / "report.html", shot)
    assert check.problems == []
    assert check.images == 3  # Fig. 5a, Fig. 5b, the accuracy heat map
    with Image.open(shot) as image:
        assert image.size == check.size and check.size[0] == 1280
        assert check.size[1] > 2000  # the whole page, not one viewport


def test_the_browser_check_sees_a_broken_page(tmp_path, capsys):
    _chromium_or_skip()
    from PIL import Image

    from sb3_toss.browser import main

    white = io.BytesIO()
    Image.new("RGB", (20, 20), "white").save(white, format="PNG")
    good = base64.b64encode(white.getvalue())
    page = tmp_path / "broken.html"
    page.write_text(
        "<html><body style='background:#fff'><h1>x</h1>"
        "<img src='data:image/png;base64,AAAA'>"  # not a PNG: not decoded
        "<img src='missing.png'>"  # a file that is not there: not decoded, request failed
        f"<pre>{'x' * 400}</pre>"  # wider than the window
        f"<img src='data:image/png;base64,{good.decode()}' width='200' height='200'>"  # white
        "</body></html>"
    )
    assert main([str(page)]) == 1
    out = capsys.readouterr().out
    assert out.count("image not decoded") == 2
    assert "image not painted" in out and "request failed: file://" in out
    assert "console error: Failed to load resource" in out
    assert "page wider than the window: " in out
    assert "3 image(s), 6 problem(s)" in out


def test_the_browser_check_bad_input(tmp_path, capsys, monkeypatch):
    from sb3_toss.browser import main

    page = tmp_path / "page.html"
    page.write_text("<html></html>")
    cases = [
        ([str(tmp_path / "nope.html")], f"no such page: '{tmp_path / 'nope.html'}'"),
        ([str(page), "--width", "10"], "--width must be at least 320, got 10"),
        ([str(page), "--screenshot", str(tmp_path / "no" / "s.png")], "--screenshot: no such"),
        ([str(page), "--screenshot", str(tmp_path)], f"--screenshot {tmp_path}: is a folder"),
    ]
    for argv, message in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: {message}") and err.count("\n") == 1
    monkeypatch.setenv("SB3_TOSS_CHROMIUM", "no-such-browser")
    pytest.importorskip("playwright.sync_api", reason="the browser extra is not installed")
    assert main([str(page)]) == 2
    assert capsys.readouterr().err == (
        "error: SB3_TOSS_CHROMIUM='no-such-browser' is not an executable\n"
    )
