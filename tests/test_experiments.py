"""mjnav.experiments and ``mjnav suite``: presets, the paper's grid, resume, retries, a learner trial.

The runs use real environments, agents and A3C with tiny budgets (16-32 px images, episodes of
tens of steps), through the local process-pool backend.
"""

import csv
import json
import re
import os
import shutil

import pytest

from mjnav import cli, experiments
from mjnav.world import maps
from mjnav.backends import LocalBackend
from mjnav.train import A3CConfig
from mjnav.experiments import (LEARNER, RANDOM_MAP_STAGE, STAGES, expand, load_preset,
                               parse_preset, run_suite)

BASELINES = ("random", "wall_follower", "explorer", "oracle")

TINY = """
agent = "random"
baselines = ["oracle"]
image_size = 16
episode_steps = 30
max_retries = 1
[train]
steps = 100
[eval]
episodes = 1
[stages]
stages = [1]
maps = [127, 169]
"""


def _write(tmp_path, text, name="tiny.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _result(root, trial_id):
    return json.loads((root / "trials" / trial_id / "result.json").read_text())


def _quiet(lines):
    return lambda line: lines.append(line)


# ---- presets and the grid ----------------------------------------------------------------------

def test_shipped_presets_load():
    assert set(experiments.shipped_presets()) >= {"smoke", "paper"}
    paper = load_preset("paper")
    assert paper.agent == LEARNER and paper.baselines == BASELINES
    assert (paper.image_size, paper.episode_steps, paper.eval.episodes) == (84, 1200, 100)
    assert paper.train.steps >= 10_000_000 and paper.train.random_map_steps >= 10_000_000
    assert paper.stages.maps == maps.PAPER_MAPS
    smoke = load_preset("smoke")
    assert smoke.train.steps <= 5000 and smoke.image_size <= 42 and smoke.eval.episodes <= 3


def test_paper_grid():
    preset = load_preset("paper")
    trials = expand(preset)
    learner = [t for t in trials if t.train is not None]
    eval_only = [t for t in trials if t.train is None]
    assert all(t.agent == LEARNER for t in learner)
    assert {t.agent for t in eval_only} == set(BASELINES)

    # Study 1, stages 1-4: one model per stage and map, evaluated there.
    static = [t for t in learner if t.train.stage != RANDOM_MAP_STAGE]
    assert len(static) == 4 * 10
    assert {(t.train.stage, t.train.map_ids) for t in static} == {
        (s, (m,)) for s in STAGES[:4] for m in maps.PAPER_MAPS}
    for t in static:
        (ev,) = t.evals
        assert (ev.stage, ev.map_ids, ev.study) == (t.train.stage, t.train.map_ids, "stages")
        assert ev.episodes == 100 and ev.task_spec().apple_prob == 0.0
        assert t.train.steps == 10_000_000 and t.train.workers == 16 and t.cpus == 17

    # The random-map models: K = 1, 10, 100, 500 and the merged 1000-map one.
    random_map = {len(t.train.map_ids): t for t in learner if t.train.stage == RANDOM_MAP_STAGE}
    assert sorted(random_map) == [1, 10, 100, 500, 1000]
    assert len(learner) == 45
    for k, t in random_map.items():
        assert t.train.map_ids == tuple(range(1, k + 1))
        unseen = [e for e in t.evals if e.study == "unseen"]
        assert len(unseen) == 4
        assert {(e.task_spec().random_textures, e.task_spec().apple_prob) for e in unseen} == {
            (True, 0.0), (True, 0.25), (False, 0.0), (False, 0.25)}
        assert all(e.map_set == "09x09-testing" and e.map_ids == tuple(range(1, 101))
                   and e.stage == RANDOM_MAP_STAGE for e in unseen)
    merged = random_map[1000]
    assert merged.studies == ("stages", "unseen", "planning", "attention")
    (stage5,) = [e for e in merged.evals if e.study == "stages"]
    assert stage5.map_ids == maps.PAPER_MAPS and stage5.stage == RANDOM_MAP_STAGE
    planning = {(e.planning_map, e.planning_side): e for e in merged.evals if e.study == "planning"}
    cells = {name: (maps.PLANNING_MAPS[name], (1, 1), (1, 7)) for name in maps.PLANNING_MAPS}
    assert set(planning) == {(n, s) for n in cells for s in ("left", "right")}
    for (name, side), e in planning.items():
        map_id, left, right = cells[name]
        assert e.map_set == "09x09-planning" and e.map_ids == (map_id,)
        assert e.stage == "static_goal_static_spawn_static_map"
        assert tuple(e.task_spec().goal_cell) == (left if side == "left" else right)
        maze = maps.load("09x09-planning", map_id)
        spawn_col = maze.spawn_cells[0][1]
        goal_col = e.task_spec().goal_cell[1]
        assert (goal_col < spawn_col) if side == "left" else (goal_col > spawn_col)
    assert [a.label for a in merged.attention] == ["stage5-1000-on-589"]
    (static_127,) = [t for t in static if t.train.stage == STAGES[0] and t.train.map_ids == (127,)]
    assert [a.map_id for a in static_127.attention] == [127]

    # Baselines: one eval-only trial per distinct evaluation (40 + 1 + 4 + 6 of them).
    labels = {e.label for t in learner for e in t.evals}
    assert len(labels) == 51
    for agent in BASELINES:
        mine = [t for t in eval_only if t.agent == agent]
        assert len(mine) == 51 and {t.evals[0].label for t in mine} == labels
        assert all(len(t.evals) == 1 and t.cpus == 16 for t in mine)
    assert len(trials) == 45 + 4 * 51

    # Ids: unique, readable, stable, and a change of spec changes them.
    ids = [t.id for t in trials]
    assert len(set(ids)) == len(ids)
    assert merged.id.startswith("nav_a3c-stage5-train1000-seed0-")
    assert ids == [t.id for t in expand(load_preset("paper"))]
    bumped = parse_preset(preset.source.replace("episodes = 100 ", "episodes = 99 "))
    assert bumped.eval.episodes == 99
    assert not set(ids) & {t.id for t in expand(bumped)}


def test_smoke_grid_merges_and_is_small():
    trials = expand(load_preset("smoke"))
    learner = [t for t in trials if t.train is not None]
    assert len(learner) == 2
    (merged,) = [t for t in learner if t.train.stage == RANDOM_MAP_STAGE]
    assert merged.studies == ("stages", "unseen", "planning")
    assert sum(t.train is None for t in trials) == 4 * 6


def test_baseline_agent_trains_nothing():
    preset = parse_preset(TINY)
    trials = expand(preset)
    assert [t.agent for t in trials] == ["random", "random", "oracle", "oracle"]
    assert all(t.train is None for t in trials)


@pytest.mark.parametrize("edit, match", [
    (("[stages]", "[stages]\nbogus = 1"), "stages: unknown keys"),
    (("stages = [1]", "stages = [6]"), "stages.stages"),
    (("maps = [127, 169]", "maps = [127, 1001]"), "1001"),
    (("agent = \"random\"", "agent = \"random\"\nseeds = []"), "seeds"),
    (("[train]", "[train]\na3c = {task = \"x\"}"), "set by the suite"),
    (("[stages]", "[planning]\n[planning.maps.square]\nmap_id = 2\nleft = [0, 0]\nright = [1, 7]\n"
                  "[stages]"), "planning.maps.square.left"),
    (("[eval]\nepisodes = 1", "[eval]\nepisodes = 0"), "eval.episodes"),
])
def test_bad_presets_are_refused(edit, match):
    old, new = edit
    assert old in TINY
    with pytest.raises(ValueError, match=match):
        parse_preset(TINY.replace(old, new))


def test_unknown_preset_name():
    with pytest.raises(ValueError, match="smoke"):
        load_preset("no-such-preset")


# ---- running: resume, refusal, failures -------------------------------------------------------

def test_resume_skips_finished_trials(tmp_path):
    preset_path = _write(tmp_path, TINY)
    root = tmp_path / "out"
    lines = []
    report = run_suite(preset_path, root, LocalBackend(), log=_quiet(lines))
    assert not report.not_done and len(report.trials) == 4
    assert len(report.rows) == 4
    assert {r["agent"] for r in report.rows} == {"random", "oracle"}
    assert sum("start" in line for line in lines) == 4
    with open(root / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["trial_id"] for r in rows] == [t.id for t in report.trials]
    assert rows[0]["study"] == "stages" and rows[0]["stage"] == "1" and rows[0]["map_id"] == "127"
    assert (root / "preset.toml").read_text() == TINY
    stamps = {t.id: os.stat(root / "trials" / t.id / "result.json").st_mtime_ns
              for t in report.trials}
    summary = (root / "summary.csv").read_text()

    lines.clear()
    again = run_suite(preset_path, root, LocalBackend(), log=_quiet(lines))
    assert not any(" start " in line for line in lines), lines
    assert "4 already done, 0 to run" in lines[0]
    assert {t.id: os.stat(root / "trials" / t.id / "result.json").st_mtime_ns
            for t in again.trials} == stamps
    assert all(_result(root, t.id)["attempts"] == 1 for t in again.trials)
    assert (root / "summary.csv").read_text() == summary


def test_another_preset_is_refused(tmp_path):
    root = tmp_path / "out"
    one = TINY.replace("maps = [127, 169]", "maps = [127]").replace('baselines = ["oracle"]',
                                                                    "baselines = []")
    run_suite(_write(tmp_path, one), root, LocalBackend(), log=_quiet([]))
    other = one.replace("episodes = 1", "episodes = 2")
    with pytest.raises(ValueError, match="another preset.*eval"):
        run_suite(_write(tmp_path, other, "other.toml"), root, LocalBackend(), log=_quiet([]))
    # Execution-only keys may change; the CLI refuses with one line and status 2.
    run_suite(_write(tmp_path, one.replace("max_retries = 1", "max_retries = 3"), "r.toml"),
              root, LocalBackend(), log=_quiet([]))
    assert cli.main(["suite", "--preset", str(tmp_path / "other.toml"),
                     "--out", str(root)]) == 2


def test_failed_trial_is_recorded_retried_and_resumed(tmp_path, capsys):
    preset_path = _write(tmp_path, TINY)
    root = tmp_path / "out"
    preset = parse_preset(TINY)
    trials = expand(preset)
    victim = trials[1]
    # A real failure: a file where the trial's eval folder must go.
    experiments.claim_root(root, preset)
    (root / "trials" / victim.id).mkdir(parents=True)
    (root / "trials" / victim.id / "eval").write_text("in the way")

    assert cli.main(["suite", "--preset", str(preset_path), "--out", str(root),
                     "--parallel", "2"]) == 1
    captured = capsys.readouterr()
    assert f"FAILED {victim.id}" in captured.out and "will retry" in captured.out
    assert "no retries left" in captured.out and "1 trial(s) failed" in captured.err
    failed = _result(root, victim.id)
    assert failed["status"] == "failed" and failed["attempts"] == 2  # 1 + max_retries
    assert "Traceback" in failed["error"] and "eval" in failed["error"]
    assert failed["rows"] == []
    with open(root / "summary.csv") as f:
        assert victim.id not in f.read()
    others = {t.id: os.stat(root / "trials" / t.id / "result.json").st_mtime_ns
              for t in trials if t is not victim}

    (root / "trials" / victim.id / "eval").unlink()
    assert cli.main(["suite", "--preset", str(preset_path), "--out", str(root)]) == 0
    fixed = _result(root, victim.id)
    assert fixed["status"] == "done" and fixed["attempts"] == 3 and fixed["error"] is None
    assert {t: os.stat(root / "trials" / t / "result.json").st_mtime_ns for t in others} == others
    with open(root / "summary.csv") as f:
        assert [r["trial_id"] for r in csv.DictReader(f)] == [t.id for t in trials]


def test_a_preset_that_is_not_utf8_is_named(tmp_path, capsys):
    path = tmp_path / "latin1.toml"
    path.write_bytes(TINY.replace('agent = "random"', 'agent = "random"\nname = "caf\xe9"')
                     .encode("latin-1"))
    with pytest.raises(ValueError, match=rf"preset {re.escape(str(path))} is not UTF-8 text"):
        load_preset(path)
    assert cli.main(["suite", "--preset", str(path), "--out", str(tmp_path / "o"),
                     "--dry-run"]) == 2
    assert "is not UTF-8" in capsys.readouterr().err


def test_dry_run_refuses_an_unknown_agent(tmp_path, capsys):
    path = _write(tmp_path, TINY.replace('baselines = ["oracle"]', 'baselines = ["orakel"]'))
    assert cli.main(["suite", "--preset", str(path), "--out", "unused", "--dry-run"]) == 2
    assert "unknown agent 'orakel'" in capsys.readouterr().err


def test_dry_run_lists_trials(capsys):
    assert cli.main(["suite", "--preset", "paper", "--out", "unused", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "249 trials: 45 train a model, 204 only evaluate" in out
    assert not os.path.exists("unused")


# ---- a learner trial, end to end -------------------------------------------------------------

LEARNER_PRESET = """
agent = "nav_a3c"
baselines = ["random"]
image_size = 32
episode_steps = 40
workers = 1
[train]
steps = 200
[train.a3c]
log_interval_s = 2.0
[eval]
episodes = 1
[stages]
stages = [1]
maps = [127]
[attention]
[[attention.strips]]
label = "own-map"
train_stage = 1
train_map = 127
stage = 1
map_id = 127
"""


@pytest.mark.slow
def test_learner_trial_trains_evaluates_and_resumes(tmp_path):
    root = tmp_path / "out"
    preset_path = _write(tmp_path, LEARNER_PRESET)
    report = run_suite(preset_path, root, LocalBackend(), log=_quiet([]))
    assert not report.not_done
    learner, baseline = report.trials
    result = _result(root, learner.id)
    ckpt = root / result["checkpoint"]
    assert ckpt.is_file() and result["checkpoint"].endswith("train/checkpoint.pt")
    (row,) = result["rows"]
    assert (row["agent"], row["study"], row["train_maps"], row["train_steps"]) == (
        LEARNER, "stages", 1, 200)
    assert row["episodes"] == 1 and row["map_id"] == 127
    assert [r["agent"] for r in report.rows] == [LEARNER, "random"]
    strips = json.loads((root / "attention.json").read_text())["strips"]
    assert [(s["label"], s["checkpoint"], s["map_id"], s["image_size"]) for s in strips] == [
        ("own-map", result["checkpoint"], 127, 32)]
    log_text = (root / "trials" / learner.id / "log.txt").read_text()
    k = A3CConfig().envs_per_worker
    assert f"1 workers x {k} environments" in log_text              # the trainer's own log lines
    assert max(int(n) for n in re.findall(r"^step (\d+)/\d+ ", log_text, re.M)) >= 200

    # Lose the result and the evaluation: the rerun evaluates again but does not retrain.
    stamp = os.stat(ckpt).st_mtime_ns
    (root / "trials" / learner.id / "result.json").unlink()
    shutil.rmtree(root / "trials" / learner.id / "eval")
    run_suite(preset_path, root, LocalBackend(), log=_quiet([]))
    again = _result(root, learner.id)
    assert again["status"] == "done" and os.stat(ckpt).st_mtime_ns == stamp
    assert json.dumps(again["rows"]) == json.dumps(result["rows"])  # Deterministic evaluation.


@pytest.mark.slow
def test_sigterm_stops_the_suite_with_its_training_saved_and_a_rerun_resumes(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    from mjnav.train import load_checkpoint

    root = tmp_path / "out"
    preset = LEARNER_PRESET.replace("steps = 200", "steps = 6000").replace(
        "log_interval_s = 2.0", "log_interval_s = 1.0").replace("[attention]", "").replace(
        "[[attention.strips]]\nlabel = \"own-map\"\ntrain_stage = 1\ntrain_map = 127\n"
        "stage = 1\nmap_id = 127\n", "")
    command = [sys.executable, "-m", "mjnav", "suite", "--preset",
               str(_write(tmp_path, preset)), "--out", str(root), "--parallel", "1"]
    learner = expand(parse_preset(preset))[0]
    progress = root / "trials" / learner.id / "train" / "progress.csv"
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (progress.exists() and progress.read_text().count("\n") >= 3):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.1)
        # A second suite on the same directory is refused while this one runs.
        second = subprocess.run(command, capture_output=True, text=True)
        assert second.returncode == 1 and f"in use by pid {proc.pid}" in second.stderr
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "leaked" not in err and "Traceback" not in err
    saved = load_checkpoint(root / "trials" / learner.id / "train" / "checkpoint.pt").global_step
    assert 0 < saved < 6000

    rerun = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    log_text = (root / "trials" / learner.id / "log.txt").read_text()
    assert f"resuming from step {saved} of 6000" in log_text
    assert _result(root, learner.id)["status"] == "done"
