"""mjnav.report and ``mjnav report``: a real (tiny) suite run, then its report.

One module-scoped suite run: the learner trained 100 steps at stage 1 on map 127 and 100 steps
on the random-map stage with 1 map (that model serves the unseen maps K = 1 and the planning
maps), the oracle baseline on every evaluation, one attention strip.
"""

import csv
import math
import re
import shutil

import numpy as np
import pytest
from PIL import Image

from mjnav import cli, experiments, paper, report
from mjnav.backends import LocalBackend

PRESET = """
name = "tiny-report"
agent = "nav_a3c"
baselines = ["oracle"]
image_size = 32
episode_steps = 150
workers = 1
max_retries = 0
[train]
steps = 100
[train.a3c]
log_interval_s = 2.0
[eval]
episodes = 2
[stages]
stages = [1]
maps = [127]
[unseen]
train_map_counts = [1]
test_maps = [1]
random_textures = [true, false]
apple_probs = [0.0]
[planning]
train_maps = 1
[planning.maps.square]
map_id = 2
left = [1, 1]
right = [1, 7]
[attention]
[[attention.strips]]
label = "own-map"
train_stage = 1
train_map = 127
stage = 1
map_id = 127
"""


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("report") / "results"
    preset = experiments.parse_preset(PRESET)
    suite = experiments.run_suite(preset, root, LocalBackend(), log=lambda line: None)
    assert not suite.not_done
    return root


@pytest.fixture(scope="module")
def written(results):
    path = report.write_report(results)
    return path, path.read_text()


def _section(text, title):
    start = text.index(title)
    end = text.find("\n## ", start + 1)
    return text[start:end if end >= 0 else len(text)]


def _rows(root):
    with open(root / "summary.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_report_has_every_study_with_budgets_and_paper_numbers(results, written):
    path, text = written
    assert path == results / "report" / "report.md"
    for title in ("## Study 1", "## Study 2", "## Study 3", "## Study 4"):
        assert title in text
    assert "Skipped" not in text
    assert "100 agent steps per static-map model" in text and "2 episode(s) per map" in text
    ref = paper.results()
    stages = _section(text, "## Study 1")
    assert "training budget (agent steps, from `preset.toml`): 100" in stages
    stage1 = ref["stages"][experiments.STAGES[0]]
    assert f"| 1 | paper: NavA3C+D1D2L | – | 10 | 100 | {stage1['reward']:.2f} |" in stages
    # rliable's aggregates: one map, two episodes; the paper's mean of maps beside them.
    assert "95% stratified-bootstrap intervals" in stages
    assert re.search(rf"\| 1 \| oracle \| 1 \| 2 \| [-\d.]+ \[[-\d.]+, [-\d.]+\] \|.* \| "
                     rf"{stage1['reward']:.2f} \|", stages)
    unseen = _section(text, "## Study 2")
    assert "| 1 | textures on, apples 0 | nav_a3c | 100 |" in unseen
    # rliable's aggregates per K and variant: one held-out map, two episodes.
    assert re.search(r"\| 1 \| textures off, apples 0 \| nav_a3c \| 1 \| 2 \| [-\d.]+ \[", unseen)
    assert "textures off, apples 0 | nav_a3c" in unseen
    assert "K = 10, 100, 500, 1000" in unseen  # The paper's Ks we did not run, as text.
    planning = _section(text, "## Study 3")
    p = ref["planning_maps"]["square"]
    rate = f"{p['shortest_path_rate']:.2f} ± {p['std']:.2f}"
    assert f"| square | both | {report.PAPER_AGENT} | – | 100 | – | {rate} |" in planning
    for side in ("left", "right", "both"):
        assert f"| square | {side} | oracle |" in planning


def test_numbers_come_from_summary_csv(results, written):
    _, text = written
    rows = _rows(results)
    stage1 = [r for r in rows if r["study"] == "stages"]
    assert {r["agent"] for r in stage1} == {"nav_a3c", "oracle"}
    for r in stage1:  # The per-map table shows each row's reward as mean ± std.
        line = (f"| 1 | 127 | {r['agent']} | 0 | "
                f"{'100' if r['agent'] == 'nav_a3c' else '– (not trained)'} | 2 | "
                f"{float(r['reward']):.2f} ± {float(r['reward_std']):.2f} |")
        assert line in text
    # ... and its latency 1:>1 with the bootstrap interval that evaluate() gave the row.
    (oracle1,) = [r for r in stage1 if r["agent"] == "oracle"]
    cell = (f"| {float(oracle1['latency_rom']):.2f} [{float(oracle1['latency_rom_low']):.2f}, "
            f"{float(oracle1['latency_rom_high']):.2f}] |")
    assert any(line.startswith("| 1 | 127 | oracle | 0 |") and cell in line for line in text.splitlines())
    # The per-variant table pools the oracle's episodes; one test map: its own mean and std.
    (oracle_off,) = [r for r in rows if r["study"] == "unseen" and r["agent"] == "oracle"
                     and r["random_textures"] == "False"]
    assert (f"| – | textures off, apples 0 | oracle | – (not trained) | 1 | 2 | "
            f"{float(oracle_off['reward']):.2f} ± {float(oracle_off['reward_std']):.2f} |") in text
    # Planning: the oracle's shortest-path rate, pooled over both sides by segment counts.
    plan = [r for r in rows if r["study"] == "planning" and r["agent"] == "oracle"]
    n = sum(int(r["shortest_path_rate_n"]) for r in plan)
    mean = sum(int(r["shortest_path_rate_n"]) * float(r["shortest_path_rate"]) for r in plan
               if int(r["shortest_path_rate_n"])) / n
    assert re.search(rf"\| square \| both \| oracle \| [^|]+ \| 2 \| {n} \| {mean:.2f}", text)


def test_a_lost_or_garbled_summary_csv_loses_no_row(results, written, tmp_path):
    _, text = written
    copy = tmp_path / "results"
    shutil.copytree(results, copy)
    expected = text.replace(str(results), str(copy))  # The header names the directory.
    (copy / "summary.csv").unlink()
    assert report.write_report(copy).read_text() == expected
    (copy / "summary.csv").write_bytes(b"\xff\xfe not, a\ncsv")
    assert report.write_report(copy).read_text() == expected


def test_training_section_lists_each_model_from_its_progress_csv(results, written):
    from mjnav import curves

    _, text = written
    section = _section(text, "## Training curves")
    learners = [t for t in experiments.expand(experiments.parse_preset(PRESET))
                if t.train is not None]
    assert len(learners) == 2  # Stage 1 on map 127; the random-map stage on 1 map.
    for t, model in zip(learners, ("map 127", "1 map")):
        c = curves.read_curve(experiments.trial_dir(results, t.id) / "train" / "progress.csv")
        assert c.last_step >= 100
        stage = experiments.stage_number(t.train.stage)
        assert f"| {stage} | {model} | 0 | {c.last_step:,} of 100 | {c.wall_time / 60:.1f} |" \
            in section


def test_figures_are_valid_pngs(results, written):
    path, text = written
    names = re.findall(r"!\[[^]]*\]\(([^)]+\.png)\)", text)
    assert names[:2] == [report.FIG_STAGES, report.FIG_UNSEEN]
    strips = [n for n in names if n.startswith("attention_")]
    assert strips == ["attention_own-map.png", "attention_own-map-unseen-09x09-testing-1.png"]
    for name in names:
        with Image.open(path.parent / name) as im:
            im.verify()
        with Image.open(path.parent / name) as im:
            assert im.format == "PNG" and im.size[0] > 300 and im.size[1] > 150
            assert np.asarray(im.convert("L")).std() > 5  # Not a blank canvas.
    assert not list(path.parent.glob(".*.tmp"))  # Atomic writes leave no temporaries.


def test_cli_prints_where_it_wrote_and_drops_stale_figures(results, written, capsys):
    stale = results / "report" / "attention_gone.png"
    stale.write_bytes(b"old")
    assert cli.main(["report", str(results), "--no-attention"]) == 0
    out = capsys.readouterr().out
    assert f"wrote {results / 'report' / 'report.md'}" in out
    text = (results / "report" / "report.md").read_text()
    assert "not drawn (--no-attention)" in text
    assert not stale.exists() and not list((results / "report").glob("attention_*.png"))
    assert (results / "report" / report.FIG_STAGES).is_file()
    report.write_report(results)  # Leave the full report for the other tests' order.


def test_missing_studies_are_noted(tmp_path):
    root = tmp_path / "partial"
    text = PRESET.split("[unseen]")[0]  # Studies 1 only; nothing finished yet.
    experiments.claim_root(root, experiments.parse_preset(text))
    experiments.write_summary(root / "summary.csv", [])
    md = report.write_report(root).read_text()
    assert "no finished rows yet (0 of 2 trials of this study done)" in _section(md, "## Study 1")
    for title, table in (("## Study 2", "unseen"), ("## Study 3", "planning"),
                         ("## Study 4", "attention")):
        assert f"the preset has no `[{table}]` study" in _section(md, title)
    assert "figures: none" in md and not list((root / "report").glob("*.png"))


def test_not_a_results_directory(tmp_path, capsys):
    with pytest.raises(report.NotAResultsDir, match="no preset.toml"):
        report.write_report(tmp_path)
    with pytest.raises(ValueError, match="not a directory"):
        report.write_report(tmp_path / "missing")
    (tmp_path / "preset.toml").write_text("agent = 3\n")
    with pytest.raises(ValueError, match="unreadable preset.toml"):
        report.write_report(tmp_path)
    assert cli.main(["report", str(tmp_path / "missing")]) == 2
    assert "is not a directory" in capsys.readouterr().err
    assert not (tmp_path / "report").exists()


def test_latency_cell_with_and_without_its_interval():
    from mjnav.report.tables import fmt_ci

    assert fmt_ci(1.1285, 0.9345, 1.3332) == "1.13 [0.93, 1.33]"
    assert fmt_ci(1.0, None, None) == "1.00"  # A row written before rows had the interval.
    assert fmt_ci(float("nan"), 0.5, 1.5) == "–"


def test_pooled_statistics():
    rows = [{"episodes": 2, "reward": 1.0, "reward_std": math.sqrt(2)},   # episodes 0, 2
            {"episodes": 3, "reward": 4.0, "reward_std": 1.0}]            # episodes 3, 4, 5
    mean, std, n = report.pooled(rows, "reward")
    episodes = [0, 2, 3, 4, 5]
    assert n == 5 and mean == pytest.approx(np.mean(episodes))
    assert std == pytest.approx(np.std(episodes, ddof=1))
    assert report.pooled([{"episodes": 0, "reward": float("nan")}], "reward")[2] == 0
