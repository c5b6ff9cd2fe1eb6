"""mjnav.evaluate and ``mjnav eval``: metrics on a known corridor, determinism, resume, bad input."""

import csv
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from mjnav import cli, metrics
from mjnav.world import maps
from mjnav.evaluate import (CONFIG_FILE, EPISODES_FILE, POOL_RESTARTS, SNAPSHOT_FILE,
                            SUMMARY_COLUMNS, SUMMARY_FILE, evaluate, read_records,
                            summarize_records)
from mjnav.files import DirectoryLocked, file_sha256
from procfs import children, cmdline

STATIC = "static_goal_static_spawn_static_map"
RANDOM_GOAL = "random_goal_random_spawn_static_map"
CORRIDOR = "*******\n*P   G*\n*******\n"  # Spawn (1, 1), goal (1, 5): 4 m apart.
CORRIDOR_KWARGS = {"maze": CORRIDOR, "image_size": 16, "episode_steps": 150, "apple_prob": 0.0}
SMALL = {"image_size": 16, "episode_steps": 100}
FORWARD, TURN_LEFT, TURN_RIGHT = 0, 2, 3
HALF_TURN_STEP = math.radians(11.25)  # Half the 22.5 degrees of one turn step.


class PursueGoal:
    """Turns toward the goal until within half a turn step of it, then goes forward.

    The spawn heading is random, so it first turns to face +x along the corridor; it steers with
    the privileged ``goal_position`` so that it never drifts into a wall.  Module level, so that
    it pickles.
    """

    def __init__(self, env, seed=0):
        pass

    def reset(self):
        pass

    def act(self, timestep):
        obs = timestep.observation
        (gx, gy), (x, y) = obs["goal_position"], obs["position"]
        error = (math.atan2(gy - y, gx - x) - float(obs["yaw"]) + math.pi) % (2 * math.pi) - math.pi
        if abs(error) <= HALF_TURN_STEP + 1e-6:
            return FORWARD
        return TURN_LEFT if error > 0 else TURN_RIGHT


def _lines(out_dir):
    with open(os.path.join(out_dir, EPISODES_FILE)) as f:
        return f.read().splitlines()


def _keys(records):
    return [(r["map_id"], r["episode"]) for r in records]


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    out = tmp_path_factory.mktemp("corridor")
    rows = evaluate(PursueGoal, STATIC, "custom", [0], 4, out, seed=3,
                    task_kwargs=CORRIDOR_KWARGS, progress=False)
    return out, rows, read_records(out / EPISODES_FILE)


# ---- summaries from hand-made records ----
def _record(episode, hit_steps, paths, shortest, manhattan, success, p, l, spr, reward=0.0):
    return {"agent": "a", "task": STATIC, "map_set": "s", "map_id": 1, "episode": episode,
            "reward": reward, "goals": len(hit_steps), "hit_steps": hit_steps,
            "segment_path_lengths": paths, "segment_shortest_lengths": shortest,
            "segment_manhattan_lengths": manhattan, "spl_success": success,
            "spl_path_length": p, "spl_shortest_length": l, "shortest_path_rate": spr}


def test_summarize_records_known_values():
    records = [
        # Latency 2 * 10 / 40 = 0.5; DI 8 / 8 = 1; DI_manhattan 8 / 4 = 2; SPL 4 / max(8, 4) = 0.5.
        _record(1, [10, 30, 50], [5.0, 3.0], [4.0, 4.0], [2.0, 2.0], True, 8.0, 4.0, 0.5, 20.0),
        # Latency 1 * 30 / 10 = 3; DI 6 / 4 = 1.5; DI_manhattan 6 / 3 = 2; SPL 1 (p < l).
        _record(0, [30, 40], [6.0], [4.0], [3.0], True, 2.0, 3.0, 1.0, 10.0),
        # Never found: no latency, DI or shortest-path rate; SPL 0.
        _record(2, [], [], [], [], False, 9.0, 5.0, None, -1.0),
    ]
    duplicate = dict(records[0], reward=999.0)  # The first record of an episode wins.
    (row,) = summarize_records(records + [duplicate])
    assert list(row) == list(SUMMARY_COLUMNS)
    assert row["episodes"] == 3
    assert row["reward"] == pytest.approx(29 / 3) and row["goals"] == pytest.approx(5 / 3)
    assert row["latency"] == pytest.approx(1.75) and row["latency_n"] == 2
    assert row["latency_std"] == pytest.approx(np.std([0.5, 3.0], ddof=1))
    assert row["latency_rom"] == pytest.approx(np.mean([10, 30]) / np.mean([20, 10]))
    # Resamples of the two episodes with returns (ratios 0.5 and 3) lie between those ratios.
    assert 0.5 <= row["latency_rom_low"] <= row["latency_rom"] <= row["latency_rom_high"] <= 3.0
    assert row["di"] == pytest.approx(1.25) and row["di_n"] == 2
    assert row["di_manhattan"] == pytest.approx(2.0) and row["di_manhattan_std"] == 0.0
    assert row["spl"] == pytest.approx(0.5)
    assert row["spl"] == pytest.approx(metrics.spl([1, 1, 0], [8, 2, 9], [4, 3, 5]))
    assert row["shortest_path_rate"] == pytest.approx(0.75) and row["shortest_path_rate_n"] == 2
    assert summarize_records(list(reversed(records))) == [row]


# ---- a real run on a corridor with a scripted agent ----
def test_corridor_metrics_have_their_known_values(corridor):
    out, (row,), records = corridor
    assert sorted(_keys(records)) == [(0, e) for e in range(4)]
    for rec in records:
        goals = rec["goals"]
        assert goals >= 4  # ~30 steps per 4 m leg in 150 steps.
        assert rec["steps"] == 150 and len(rec["trajectory"]) == 151
        assert rec["goal_cell"] == [1, 5] and rec["spawn_cell"] == [1, 1]
        assert rec["wall_touches"] == 0 and rec["apples"] == 0
        assert rec["reward"] == pytest.approx(10.0 * goals)
        assert len(rec["hit_steps"]) == goals and rec["hit_steps"] == sorted(rec["hit_steps"])
        # Static spawn: every post-discovery segment restarts at P, 4 cells from G.
        assert rec["segment_shortest_lengths"] == [4.0] * (goals - 1)
        assert rec["segment_manhattan_lengths"] == [4.0] * (goals - 1)
        assert rec["segment_spawn_cells"] == [[1, 1]] * (goals - 1)
        assert rec["segment_visited_cells"] == [[[1, 1], [1, 2], [1, 3], [1, 4], [1, 5]]] * (goals - 1)
        assert rec["shortest_path_rate"] == 1.0
        # The goal counts 0.35 m before its centre: a straight walk is 3.65-4 m.
        assert all(3.6 < p < 4.0 for p in rec["segment_path_lengths"])
        assert rec["spl_success"] and rec["spl_shortest_length"] == 4.0
        assert 3.6 < rec["spl_path_length"] < 4.0
        # Path lengths agree with the trajectory: the segment's steps minus the goal step, whose
        # end is teleported away, plus at most one step (0.176 m).
        traj = np.array(rec["trajectory"])
        for k, (a, b) in enumerate(zip(rec["hit_steps"][:-1], rec["hit_steps"][1:])):
            walked = np.hypot(*np.diff(traj[a:b], axis=0).T).sum()
            assert walked - 0.01 < rec["segment_path_lengths"][k] < walked + 0.2
    assert row["episodes"] == 4 and row["agent"] == "test_evaluate.PursueGoal"
    assert row["spl"] == 1.0 and row["spl_std"] == 0.0  # p < l: every episode scores 1.
    assert row["shortest_path_rate"] == 1.0
    assert 0.9 < row["di"] < 1.0 and row["di"] == pytest.approx(row["di_manhattan"])
    assert row["goals"] == pytest.approx(np.mean([r["goals"] for r in records]))
    assert row["latency"] == pytest.approx(np.mean([metrics.latency_ratio(r["hit_steps"])
                                                    for r in records]))
    assert 0.7 < row["latency"] < 1.3  # No memory to exploit: finding and returning take as long.
    with open(out / SUMMARY_FILE) as f:
        (csv_row,) = list(csv.DictReader(f))
    assert float(csv_row["di"]) == pytest.approx(row["di"], abs=1e-6)
    assert int(csv_row["episodes"]) == 4


def test_rerunning_a_finished_evaluation_changes_nothing(corridor):
    out, rows, _ = corridor
    before = _lines(out)
    again = evaluate(PursueGoal, STATIC, "custom", [0], 4, out, seed=3,
                     task_kwargs=CORRIDOR_KWARGS, progress=False)
    assert again == rows and _lines(out) == before


# ---- determinism ----
def test_results_do_not_depend_on_the_number_of_workers(tmp_path):
    runs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        rows = evaluate("random", RANDOM_GOAL, "09x09-training", [127, 169], 3, out, seed=7,
                        workers=workers, task_kwargs=SMALL, progress=False)
        runs[workers] = (sorted(_lines(out)), rows, (out / SUMMARY_FILE).read_text())
    assert len(runs[1][0]) == 6 and len({json.loads(l)["seed"] for l in runs[1][0]}) == 6
    assert runs[1] == runs[2]


# ---- resume after a kill ----
RESUMED = dict(agent="random", task=RANDOM_GOAL, map_set="09x09-training", map_ids=[127],
               episodes=8, seed=1, task_kwargs={"image_size": 16, "episode_steps": 300})


def test_killed_run_resumes_without_duplicates(tmp_path):
    out = tmp_path / "killed"
    script = textwrap.dedent(f"""
        from mjnav.evaluate import evaluate
        evaluate(**{RESUMED!r}, out_dir={str(out)!r}, progress=False)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script])
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            path = out / EPISODES_FILE
            if path.exists() and path.read_bytes().count(b"\n") >= 2:
                break
            assert proc.poll() is None, "the evaluation ended before it could be killed"
            time.sleep(0.02)
        # A second process on the same directory is refused, naming the one that holds it.
        with pytest.raises(DirectoryLocked, match=rf"in use by pid {proc.pid} \(evaluate random"):
            evaluate(**RESUMED, out_dir=out, progress=False)
        proc.kill()
    finally:
        proc.wait()
    written = len(read_records(out / EPISODES_FILE))
    assert 2 <= written < 8
    with open(out / EPISODES_FILE, "a") as f:
        f.write('{"agent": "random", "task": "ran')  # The torn write of a killed run.

    evaluate(**RESUMED, out_dir=out, progress=False)  # The dead process's lock is taken over.
    lines = _lines(out)
    assert sorted(_keys(map(json.loads, lines))) == [(127, e) for e in range(8)]

    fresh = tmp_path / "fresh"
    evaluate(**RESUMED, out_dir=fresh, progress=False)
    assert sorted(lines) == sorted(_lines(fresh))
    assert (out / SUMMARY_FILE).read_text() == (fresh / SUMMARY_FILE).read_text()


# ---- lost workers ----
def _pool_workers():
    """Pids of this process's children that run multiprocessing's spawn_main (pool workers)."""
    return [pid for pid in children(os.getpid()) if "spawn_main" in cmdline(pid)]


LOST_WORKER = dict(agent="random", task=RANDOM_GOAL, map_set="09x09-training", map_ids=[127, 169],
                   episodes=3, seed=2, workers=2, task_kwargs={"image_size": 16, "episode_steps": 300})


def test_a_killed_worker_is_replaced_and_its_episodes_rerun(tmp_path, capfd):
    out = tmp_path / "lost"
    killed = []

    def kill_one_worker_after_the_first_record():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            path = out / EPISODES_FILE
            workers = _pool_workers()
            if path.exists() and path.read_bytes().count(b"\n") >= 1 and workers:
                os.kill(workers[0], signal.SIGKILL)  # As the OOM killer would.
                killed.append(workers[0])
            time.sleep(0.01)

    watcher = threading.Thread(target=kill_one_worker_after_the_first_record)
    watcher.start()
    rows = evaluate(**LOST_WORKER, out_dir=out, progress=False)
    watcher.join()
    assert killed, "no worker was killed"
    assert "a worker process died; rerunning" in capfd.readouterr().err
    assert [r["episodes"] for r in rows] == [3, 3]

    fresh = tmp_path / "fresh"
    evaluate(**LOST_WORKER, out_dir=fresh, progress=False)
    assert sorted(_lines(out)) == sorted(_lines(fresh))
    assert (out / SUMMARY_FILE).read_text() == (fresh / SUMMARY_FILE).read_text()


class DiesOnMap169:
    """An agent whose process is killed on map 169, every time: the retries must end."""

    def __init__(self, env, seed=0):
        if str(env.task.maze) == str(maps.load("09x09-training", 169)):
            os.kill(os.getpid(), signal.SIGKILL)

    def reset(self):
        pass

    def act(self, timestep):
        return FORWARD


def test_retries_are_bounded_and_finished_episodes_kept(tmp_path):
    out = tmp_path / "doomed"
    with pytest.raises(RuntimeError, match=rf"died {POOL_RESTARTS + 1} times; 2 episode\(s\) not run"):
        evaluate(DiesOnMap169, STATIC, "09x09-training", [127, 169], 2, out, workers=2,
                 task_kwargs={"image_size": 16, "episode_steps": 20}, progress=False)
    assert sorted(_keys(read_records(out / EPISODES_FILE))) == [(127, 0), (127, 1)]


# ---- a checkpoint that changes ----
def _save_tiny_checkpoint(path, seed):
    import torch

    from mjnav.agents.nav_a3c import NavA3C
    from mjnav.train.checkpoint import save_checkpoint
    from mjnav.suite import TaskSpec
    from mjnav.train.config import A3CConfig
    from mjnav.train.optim import make_optimizer

    config = A3CConfig(task=TaskSpec(image_size=32), workers=1)
    torch.manual_seed(seed)
    model = NavA3C(config.net)
    save_checkpoint(path, config, model, make_optimizer(config, model.parameters()), 0, {}, {})


def test_a_changed_checkpoint_is_not_mixed_into_a_resumed_evaluation(tmp_path):
    ckpt, out = tmp_path / "run" / "checkpoint.pt", tmp_path / "eval"
    ckpt.parent.mkdir()
    _save_tiny_checkpoint(ckpt, seed=0)
    args = dict(task=STATIC, map_set="09x09-training", map_ids=[127], seed=0,
                task_kwargs={"image_size": 32, "episode_steps": 20}, progress=False)
    evaluate(str(ckpt), episodes=2, out_dir=out, **args)
    config = json.loads((out / CONFIG_FILE).read_text())
    assert config["agent_sha256"] == file_sha256(ckpt) == file_sha256(out / SNAPSHOT_FILE)

    _save_tiny_checkpoint(ckpt, seed=1)  # The live run wrote a new checkpoint meanwhile.
    before = _lines(out)
    with pytest.raises(ValueError, match=r"as it was before it changed \(sha256 [0-9a-f]{12} then"):
        evaluate(str(ckpt), episodes=3, out_dir=out, **args)
    assert _lines(out) == before
    rows = evaluate(str(ckpt), episodes=3, out_dir=tmp_path / "eval_new", **args)
    assert rows[0]["episodes"] == 3
    # The trainer's own evaluation starts over on its new checkpoint instead.
    rows = evaluate(str(ckpt), episodes=3, out_dir=out, restart_if_agent_changed=True, **args)
    assert rows[0]["episodes"] == 3 and len(_lines(out)) == 3
    assert json.loads((out / CONFIG_FILE).read_text())["agent_sha256"] == file_sha256(ckpt)
    assert file_sha256(out / SNAPSHOT_FILE) == file_sha256(ckpt)


def test_read_records_drops_a_torn_last_line(tmp_path):
    path = tmp_path / EPISODES_FILE
    path.write_text('{"episode": 0}\n{"episode": 1}\n{"episo')
    assert read_records(path) == [{"episode": 0}, {"episode": 1}]
    read_records(path, repair=True)
    assert path.read_text() == '{"episode": 0}\n{"episode": 1}\n'
    path.write_text('{"episode": 0}\n{"epis\n{"episode": 2}\n')
    with pytest.raises(ValueError, match=":2 is not a JSON record"):
        read_records(path)


# ---- bad input ----
@pytest.mark.parametrize("kwargs, match", [
    (dict(agent="no_such_agent"), r"unknown agent 'no_such_agent'; known agents: .*random"),
    (dict(map_ids=[127, 5000]), r"map id 5000 is not in map set '09x09-training'"),
    (dict(map_ids=[]), "map_ids is empty"),
    (dict(map_ids=[127, 127]), r"map ids \[127\] are listed more than once"),
    (dict(episodes=0), "episodes must be an int >= 1, got 0"),
    (dict(episodes=-3), "episodes must be an int >= 1, got -3"),
    (dict(workers=0), "workers must be an int >= 1"),
    (dict(task="no_such_task"), "unknown nav_maze task"),
    (dict(task_kwargs={"map_id": 3}), r"task_kwargs \['map_id'\] are set by evaluate"),
    (dict(task_kwargs={"colour": 3}), r"unknown task_kwargs \['colour'\]"),
    (dict(task_kwargs={"image_size": 0}), r"image_size=0 is out of range; allowed 8\.\.1024"),
    (dict(task_kwargs={"apple_prob": 2}), r"apple_prob must be a number in \[0, 1\], got 2"),
    (dict(task=STATIC, task_kwargs={"goal_cell": (0, 0)}), r"goal_cell=\(0, 0\) is not an open cell"),
])
def test_bad_input_is_refused_before_anything_starts(tmp_path, kwargs, match):
    args = dict(agent="random", task=RANDOM_GOAL, map_set="09x09-training", map_ids=[127],
                episodes=2, out_dir=tmp_path / "out", workers=2, task_kwargs=SMALL,
                progress=False)
    with pytest.raises(ValueError, match=match):
        evaluate(**{**args, **kwargs})
    assert not _pool_workers()  # No worker process was started,
    assert not (tmp_path / "out").exists()  # nor the results directory made.


def test_an_out_dir_with_another_configuration_is_refused(corridor):
    out, _, _ = corridor
    before = _lines(out)
    with pytest.raises(ValueError, match=r"another configuration \(episodes: 4 there, 5 now; "
                                         r"seed: 3 there, 4 now\)"):
        evaluate(PursueGoal, STATIC, "custom", [0], 5, out, seed=4,
                 task_kwargs=CORRIDOR_KWARGS, progress=False)
    with pytest.raises(ValueError, match=r"agent: 'test_evaluate.PursueGoal' there, 'random' now"):
        evaluate("random", STATIC, "custom", [0], 4, out, seed=3,
                 task_kwargs=CORRIDOR_KWARGS, progress=False)
    assert _lines(out) == before


# ---- the command line ----
def test_cli_eval_prints_the_summary_table(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["eval", "--agent", "random", "--task", RANDOM_GOAL, "--maps", "127-128",
            "--episodes", "1", "--out", str(out), "--image-size", "16", "--episode-steps", "50",
            "--no-progress"]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert "reward" in printed and "SPL" in printed
    assert [line.split()[:2] for line in printed.splitlines()[1:3]] == [["random", "127"],
                                                                        ["random", "128"]]
    assert len(_lines(out)) == 2
    assert cli.main(argv + ["--agent", "nobody"]) == 2
    assert "unknown agent 'nobody'; known agents:" in capsys.readouterr().err


def test_cli_eval_sets_and_records_the_task(tmp_path, capsys):
    out = tmp_path / "task"
    argv = ["eval", "--agent", "oracle", "--task", STATIC, "--maps", "127", "--episodes", "1",
            "--out", str(out), "--image-size", "16", "--episode-steps", "60", "--no-progress",
            "--apple-prob", "0", "--textures", "fixed", "--action-set", "mirowski8",
            "--goal-cell", "1,7", "--spawn-cell", "1,5"]
    assert cli.main(argv) == 0
    recorded = json.loads((out / CONFIG_FILE).read_text())["task_kwargs"]
    assert recorded == {"image_size": 16, "episode_steps": 60, "apple_prob": 0.0,
                        "random_textures": False, "action_set": "mirowski8",
                        "goal_cell": [1, 7], "spawn_cell": [1, 5], "maze": None,
                        "maze_variations": None, "control_timestep": None,
                        "privileged_observations": [], "top_down_size": None}
    (record,) = read_records(out / EPISODES_FILE)
    assert record["goal_cell"] == [1, 7] and record["spawn_cell"] == [1, 5]
    assert record["apples"] == 0 and record["goals"] >= 1  # The oracle walks 2 cells to the goal.
    capsys.readouterr()
    assert cli.main([a if a != "0" else "0.5" for a in argv]) == 2  # Another apple_prob.
    assert "apple_prob" in capsys.readouterr().err
    assert cli.main(argv[:-2] + ["--spawn-cell", "1,x"]) == 2
    assert "'1,x' is not a cell; give ROW,COL" in capsys.readouterr().err
