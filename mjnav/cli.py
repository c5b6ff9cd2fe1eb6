"""The ``mjnav`` command line (also ``python -m mjnav``).

    mjnav video --task static_goal_static_spawn_static_map --map 127 --policy random \\
        --steps 600 --out run.mp4
    mjnav video --task random_goal_random_spawn_random_map --train-maps 1-1000 --out run.gif
    mjnav eval --agent random --task random_goal_random_spawn_static_map --maps 127,169 \\
        --episodes 20 --out results/random --workers 2
    mjnav train --task static_goal_static_spawn_static_map --map 127 --steps 1e6 --out runs/map127
    mjnav suite --preset smoke --out results/smoke [--backend ray --address auto]
    mjnav report results/smoke

A subcommand is one ``add_<name>(subparsers)`` function that declares its arguments and sets
``run=`` to a function ``args -> exit status``; list it in :data:`SUBCOMMANDS`.  Bad values end
in one line ``mjnav: error: ...`` on stderr and exit status 2: argparse errors, and every
ValueError raised while running a subcommand (the library validates its arguments with them).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Callable, Sequence

from mjnav.world import maps

PROG = "mjnav"
EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, ``mjnav: error: ...``, and exit status 2."""

    def error(self, message: str):
        command = self.prog.removeprefix(PROG).strip()
        where = f"{command}: " if command else ""
        raise _UsageError(f"{where}{message} (see '{self.prog} --help')")


class _UsageError(Exception):
    pass


def _one_line(message: str) -> str:
    return " ".join(str(message).split())


# ---- argument helpers shared by subcommands ----
parse_ids = maps.parse_ids


def task_default(name: str):
    """The default of the task setting ``name``: :class:`mjnav.suite.TaskSpec`'s field default."""
    from mjnav.suite import TaskSpec

    return getattr(TaskSpec, name)


def _cell(text: str) -> list[int]:
    """An argparse type: ``ROW,COL`` as two ints >= 0."""
    parts = text.split(",")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise argparse.ArgumentTypeError(f"{text!r} is not a cell; give ROW,COL, e.g. 1,7")
    return [int(p) for p in parts]


def add_env_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments that pick a nav_maze environment: task, maps, seed, image size."""
    from mjnav.suite import nav_maze

    g = parser.add_argument_group("environment")
    g.add_argument("--task", required=True, metavar="STAGE",
                   help=f"nav_maze stage, one of: {', '.join(nav_maze.STAGES)}")
    g.add_argument("--map-set", default=nav_maze.DEFAULT_MAP_SET,
                   help="map set (default: %(default)s)")
    g.add_argument("--map", type=int, default=None, metavar="ID",
                   help=f"map id of the static-map stages (default: {nav_maze.DEFAULT_MAP_ID})")
    g.add_argument("--train-maps", default=None, metavar="IDS",
                   help="map ids of the random-map stage, e.g. 1-1000 or 1-10,20 "
                        "(default: the whole map set)")
    g.add_argument("--seed", type=int, default=0, help="seed of the env and the agent (default: 0)")
    g.add_argument("--image-size", type=int, default=task_default("image_size"),
                   help="egocentric image size in pixels (default: %(default)s)")


def _check_map_option(task: str | None, map_id) -> None:
    """``--map`` is for the static-map stages; the random-map stage takes ``--train-maps``."""
    from mjnav.suite import nav_maze

    stage = nav_maze.STAGES.get(task)
    if stage is not None and not stage.static_map and map_id is not None:
        raise ValueError(f"--map applies to the static-map stages, not {task!r}; use --train-maps")


def build_env(args: argparse.Namespace):
    """The nav_maze environment that :func:`add_env_arguments`' options describe."""
    from mjnav.suite import TaskSpec

    _check_map_option(args.task, args.map)
    train_map_ids = None if args.train_maps is None else parse_ids(args.train_maps)
    spec = TaskSpec(stage=args.task, map_set=args.map_set, map_id=args.map,
                    train_map_ids=train_map_ids, image_size=args.image_size)
    return spec.load(args.seed)


def resolve_policy(arg: str, env, seed: int = 0):
    """Turns a ``--policy`` value into an Agent for ``env``: an agent name or a checkpoint path."""
    from mjnav.agents.registry import make_agent

    return make_agent(arg, env, seed)


# ---- subcommands ----
def add_video(subparsers) -> None:
    """``mjnav video``: record a policy's first-person and top-down views to .mp4 or .gif."""
    from mjnav.agents.registry import AGENTS
    from mjnav import video

    p = subparsers.add_parser(
        "video", help="record a policy to an .mp4 or .gif video",
        description="Runs a policy and writes its egocentric view beside a top-down map with "
                    "its trail and heading.")
    add_env_arguments(p)
    g = p.add_argument_group("video")
    g.add_argument("--policy", default="random",
                   help=f"agent name ({', '.join(sorted(AGENTS))}) or a NavA3C checkpoint "
                        "(runs/NAME/checkpoint.pt); default: %(default)s")
    g.add_argument("--steps", type=int, default=600, help="agent steps (default: %(default)s)")
    g.add_argument("--out", required=True, help=f"output file, {' or '.join(video.FORMATS)}")
    g.add_argument("--size", type=int, default=256,
                   help="height of each view in pixels; frames are size x 2*size (default: %(default)s)")
    g.add_argument("--fps", type=float, default=12, help="frames per second (default: %(default)s)")
    p.set_defaults(run=run_video)


def run_video(args: argparse.Namespace) -> int:
    """Records the video that ``mjnav video``'s arguments describe."""
    from mjnav import video

    video.check_out_path(args.out)  # Fail before building the environment.
    env = build_env(args)
    try:
        agent = resolve_policy(args.policy, env, args.seed)
        summary = video.record_episode(env, agent, args.steps, args.out, size=args.size,
                                       fps=args.fps)
    finally:
        env.close()
    print(f"wrote {summary['path']}: {summary['frames']} frames, {summary['steps']} steps, "
          f"{summary['episodes']} episode(s), reward {summary['total_reward']:.1f}, "
          f"{summary['goals']} goal(s)")
    return 0


def add_eval(subparsers) -> None:
    """``mjnav eval``: run an agent for some episodes on each map and tabulate the metrics."""
    from mjnav.agents.registry import AGENTS
    from mjnav.suite import nav_maze

    p = subparsers.add_parser(
        "eval", help="evaluate an agent: episodes.jsonl, summary.csv and a table",
        description="Runs EPISODES episodes of an agent on each map, in worker processes, and "
                    "writes OUT/config.json, OUT/episodes.jsonl (one line per episode) and "
                    "OUT/summary.csv (one row per map).  Rerunning with the same arguments "
                    "resumes an interrupted evaluation; other arguments are refused.")
    g = p.add_argument_group("environment")
    g.add_argument("--task", required=True, metavar="STAGE",
                   help=f"nav_maze stage, one of: {', '.join(nav_maze.STAGES)}")
    g.add_argument("--map-set", default=nav_maze.DEFAULT_MAP_SET,
                   help="map set (default: %(default)s)")
    g.add_argument("--maps", required=True, metavar="IDS",
                   help="map ids, e.g. 127,169 or 1-10,20; on the random-map stage each row "
                        "runs on one of these maps")
    g.add_argument("--image-size", type=int, default=task_default("image_size"),
                   help="egocentric image size in pixels (default: %(default)s)")
    g.add_argument("--episode-steps", type=int, default=task_default("episode_steps"),
                   help="agent steps per episode (default: %(default)s)")
    g.add_argument("--apple-prob", type=float, default=task_default("apple_prob"), metavar="P",
                   help="probability of an apple on each free cell; the paper evaluates studies "
                        "1 and 3 with 0 (default: %(default)s)")
    g.add_argument("--textures", choices=("random", "fixed"), default="random"
                   if task_default("random_textures") else "fixed",
                   help="wall textures drawn per episode, or one fixed set (default: %(default)s)")
    g.add_argument("--action-set", choices=tuple(nav_maze.ACTION_SETS),
                   default=task_default("action_set"), help="discrete actions (default: %(default)s)")
    g.add_argument("--goal-cell", type=_cell, default=None, metavar="ROW,COL",
                   help="the goal's cell, for the static-goal stages (default: the map's)")
    g.add_argument("--spawn-cell", type=_cell, default=None, metavar="ROW,COL",
                   help="the spawn's cell, for the static-spawn stages (default: the map's)")
    g = p.add_argument_group("evaluation")
    g.add_argument("--agent", "--checkpoint", dest="agent", required=True,
                   help=f"agent name ({', '.join(sorted(AGENTS))}) or a NavA3C checkpoint "
                        "(runs/NAME/checkpoint.pt)")
    g.add_argument("--episodes", type=int, default=10,
                   help="episodes per map (default: %(default)s)")
    g.add_argument("--out", required=True, metavar="DIR", help="output directory")
    g.add_argument("--workers", type=int, default=1,
                   help="worker processes; results do not depend on it (default: %(default)s)")
    g.add_argument("--seed", type=int, default=0,
                   help="seed of the episodes' seeds (default: %(default)s)")
    g.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(run=run_eval)


def eval_task_kwargs(args: argparse.Namespace) -> dict:
    """The task arguments of ``mjnav eval``: every setting named, as config.json records it."""
    kwargs = {"image_size": args.image_size, "episode_steps": args.episode_steps,
              "apple_prob": args.apple_prob, "random_textures": args.textures == "random",
              "action_set": args.action_set}
    for name in ("goal_cell", "spawn_cell"):
        if getattr(args, name) is not None:
            kwargs[name] = getattr(args, name)
    return kwargs


def run_eval(args: argparse.Namespace) -> int:
    """Runs the evaluation that ``mjnav eval``'s arguments describe and prints its summary."""
    import os

    from mjnav import evaluate

    rows = evaluate.evaluate(
        args.agent, args.task, args.map_set, parse_ids(args.maps), args.episodes, args.out,
        seed=args.seed, workers=args.workers, progress=not args.no_progress,
        task_kwargs=eval_task_kwargs(args))
    print(evaluate.format_summary(rows))
    print(f"wrote {os.path.join(args.out, evaluate.SUMMARY_FILE)} and "
          f"{os.path.join(args.out, evaluate.EPISODES_FILE)}")
    return 0


def add_suite(subparsers) -> None:
    """``mjnav suite``: the paper's whole study from a preset, resumable, locally or on Ray."""
    from mjnav import backends, experiments

    p = subparsers.add_parser(
        "suite", help="run the paper's whole study from a preset (resumable; local or Ray)",
        description="Expands a preset into trials (train NavA3C, then evaluate it; the "
                    "baselines on every evaluation) and runs those not finished in OUT: "
                    "OUT/trials/ID/result.json per trial, OUT/summary.csv with every row, "
                    "OUT/attention.json, OUT/suite.log.  Rerunning the same command resumes; "
                    "another preset in the same OUT is refused.")
    p.add_argument("--preset", required=True, metavar="NAME|FILE",
                   help=f"a shipped preset ({', '.join(experiments.shipped_presets())}) or a "
                        "preset TOML file (copy a shipped one to start)")
    p.add_argument("--out", required=True, metavar="DIR", help="results directory")
    p.add_argument("--backend", choices=backends.BACKENDS, default="local",
                   help="where trials run: spawn processes here, or Ray tasks (default: %(default)s)")
    p.add_argument("--address", default=None,
                   help="the Ray cluster: auto, or ray://HOST:PORT (default: start a local one)")
    p.add_argument("--parallel", type=int, default=None, metavar="N",
                   help="trials at a time (default: local, as many as fit in the CPUs; "
                        "ray, all submitted and Ray queues them)")
    p.add_argument("--dry-run", action="store_true", help="list the trials and exit")
    p.set_defaults(run=run_suite)


def run_suite(args: argparse.Namespace) -> int:
    """Runs ``mjnav suite``; 0 when every trial finished, 1 when some failed past their retries."""
    from mjnav import backends, experiments

    preset = experiments.load_preset(args.preset)
    if args.dry_run:
        trials = experiments.expand(preset)
        experiments.check_trials(trials)  # What the real run would refuse, the dry run refuses.
        for t in trials:
            evals = ", ".join(e.label for e in t.evals)
            print(f"{t.id}  [{', '.join(t.studies)}] cpus={t.cpus} evals: {evals}")
        n_train = sum(t.train is not None for t in trials)
        print(f"{len(trials)} trials: {n_train} train a model, {len(trials) - n_train} only evaluate")
        return 0
    backend = backends.make_backend(args.backend, args.address, args.parallel)
    report = experiments.run_suite(preset, args.out, backend)
    print(experiments.format_report(report.rows))
    if report.not_done:
        print(f"{PROG}: {len(report.not_done)} trial(s) failed: {', '.join(report.not_done)}; "
              f"errors in {args.out}/trials/ID/result.json; rerun the same command to retry",
              file=sys.stderr)
        return 1
    return 0


def _count(text: str) -> int:
    """An integer count that may be written like 2e6 or 2_000_000."""
    try:
        value = float(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not math.isfinite(value) or value != int(value):
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}")
    return int(value)


def _key_value(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        parsed = json.loads(value)
    except ValueError:
        parsed = value
    return key.strip(), parsed


# ``mjnav train`` option -> field of its A3CConfig's TaskSpec.
_TRAIN_TASK_FIELDS = {"task": "stage", "map_set": "map_set", "map": "map_id", "image_size": "image_size",
                      "apple_prob": "apple_prob", "episode_steps": "episode_steps"}
# ``mjnav train`` option -> A3CConfig field.
_TRAIN_FIELDS = {"seed": "seed", "steps": "total_steps",
                 "workers": "workers", "envs_per_worker": "envs_per_worker", "rollout": "rollout",
                 "update_groups": "update_groups", "vtrace": "vtrace",
                 "gamma": "gamma", "gae_lambda": "gae_lambda", "reward_scale": "reward_scale",
                 "wall_penalty_weight": "wall_penalty_weight", "novelty_bonus": "novelty_bonus",
                 "novelty_schedule": "novelty_schedule",
                 "entropy_coef": "entropy_coef", "optimizer": "optimizer", "lr": "lr",
                 "lr_schedule": "lr_schedule", "entropy_schedule": "entropy_schedule",
                 "grad_clip": "max_grad_norm",
                 "log_interval": "log_interval_s", "checkpoint_interval": "checkpoint_interval_s",
                 "eval_episodes": "eval_episodes", "eval_greedy": "eval_greedy"}


def add_train(subparsers) -> None:
    """``mjnav train``: NavA3C+D1D2L with Hogwild A3C on one stage; resumable.

    Every option defaults to None, meaning: the named config's value for a new run, the saved
    ``config.json`` value with ``--resume``.
    """
    from mjnav.suite import nav_maze
    from mjnav.train import NAMED_CONFIGS, A3CConfig
    from mjnav.train.config import SCHEDULES

    p = subparsers.add_parser(
        "train", help="train NavA3C+D1D2L with Hogwild A3C",
        description="Trains NavA3C+D1D2L on a nav_maze stage with N Hogwild worker processes of K "
                    "environments each and writes OUT/config.json, progress.csv, TensorBoard "
                    "events, checkpoint.pt (atomically, periodically), eval/ and eval.json.  "
                    "--resume continues a killed run.")
    d = {f.name: f.default for f in dataclasses.fields(A3CConfig)}
    g = p.add_argument_group("environment")
    g.add_argument("--task", metavar="STAGE", default=None,
                   help=f"nav_maze stage (required for a new run): {', '.join(nav_maze.STAGES)}")
    g.add_argument("--map-set", default=None, help=f"map set (default: {task_default('map_set')})")
    g.add_argument("--map", type=int, default=None, metavar="ID",
                   help=f"map of the static-map stages (default: {nav_maze.DEFAULT_MAP_ID})")
    g.add_argument("--train-maps", default=None, metavar="IDS",
                   help="map pool of the random-map stage, e.g. 1-1000 or 1,5,9-12 (default: the whole set)")
    g.add_argument("--maze", default=None, metavar="FILE",
                   help="a hand-made maze (entity text file) instead of the map set; static-map stages")
    g.add_argument("--episode-steps", metavar="N", type=_count, default=None,
                   help=f"agent steps per episode (default: {task_default('episode_steps')}, the paper's)")
    g.add_argument("--apple-prob", metavar="P", type=float, default=None,
                   help=f"fraction of apple cells filled (default: {task_default('apple_prob')})")
    g.add_argument("--image-size", metavar="PIXELS", type=int, default=None,
                   help=f"egocentric image size (default: {task_default('image_size')})")
    g.add_argument("--seed", metavar="N", type=int, default=None, help=f"run seed (default: {d['seed']})")
    t = p.add_argument_group("training")
    t.add_argument("--out", required=True, metavar="DIR", help="run directory, e.g. runs/NAME")
    t.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its checkpoint (options not given keep "
                        "their saved values; only --steps may change)")
    t.add_argument("--config", choices=tuple(NAMED_CONFIGS), default=None,
                   help="named settings to start from: 'mjnav' (the default) or 'paper' (Dhiman et "
                        "al.'s: Adam 1e-4, 20-step returns, raw rewards, entropy 1e-3, depth cost 33)")
    t.add_argument("--steps", metavar="N", type=_count, default=None,
                   help=f"total agent steps over all workers (default: {d['total_steps']})")
    t.add_argument("--workers", metavar="N", type=int, default=None,
                   help=f"worker processes (default: {d['workers']})")
    t.add_argument("--envs-per-worker", metavar="K", type=int, default=None,
                   help=f"environments each worker steps in lockstep (default: {d['envs_per_worker']})")
    t.add_argument("--rollout", metavar="T", type=int, default=None,
                   help=f"steps per environment per update (default: {d['rollout']})")
    t.add_argument("--update-groups", metavar="G", type=int, default=None,
                   help=f"learn each rollout in G updates of K/G environments each, acting at batch K "
                        f"(default: {d['update_groups']})")
    t.add_argument("--vtrace", action=argparse.BooleanOptionalAction, default=None,
                   help=f"correct later update groups' off-policy lag with V-trace weights "
                        f"(default: {d['vtrace']})")
    t.add_argument("--gamma", metavar="G", type=float, default=None, help=f"discount (default: {d['gamma']})")
    t.add_argument("--gae-lambda", metavar="L", type=float, default=None,
                   help=f"GAE lambda, 1 for plain n-step returns (default: {d['gae_lambda']})")
    t.add_argument("--reward-scale", metavar="S", type=float, default=None,
                   help=f"rewards are multiplied by S in the returns (default: {d['reward_scale']})")
    t.add_argument("--wall-penalty-weight", metavar="W", type=float, default=None,
                   help=f"weight of the -0.2 wall penalty in the returns; the evaluated reward keeps "
                        f"it (default: {d['wall_penalty_weight']})")
    t.add_argument("--novelty-bonus", metavar="B", type=float, default=None,
                   help=f"reward in the returns for each step into a maze cell new to the trip; "
                        f"0 is off (default: {d['novelty_bonus']})")
    t.add_argument("--novelty-schedule", choices=SCHEDULES, default=None,
                   help="keep the novelty bonus for the whole run, or fade it to 0 at the last step "
                        f"(default: {d['novelty_schedule']})")
    t.add_argument("--entropy-coef", metavar="C", type=float, default=None,
                   help=f"entropy cost (default: {d['entropy_coef']})")
    t.add_argument("--entropy-schedule", choices=SCHEDULES, default=None,
                   help=f"entropy-cost schedule: constant, or linear to 0 at the last step "
                        f"(default: {d['entropy_schedule']})")
    t.add_argument("--optimizer", choices=("adam", "rmsprop"), default=None,
                   help=f"shared optimizer (default: {d['optimizer']})")
    t.add_argument("--lr", metavar="LR", type=float, default=None, help=f"learning rate (default: {d['lr']})")
    t.add_argument("--lr-schedule", choices=SCHEDULES, default=None,
                   help=f"learning-rate schedule (default: {d['lr_schedule']})")
    t.add_argument("--grad-clip", metavar="NORM", type=float, default=None,
                   help=f"global gradient-norm clip (default: {d['max_grad_norm']})")
    t.add_argument("--set", action="append", type=_key_value, default=None, metavar="KEY=VALUE",
                   help="set any A3CConfig field, e.g. --set depth1_coef=33 --set value_coef=1 "
                        "(repeatable; JSON values)")
    t.add_argument("--net", action="append", type=_key_value, default=None, metavar="KEY=VALUE",
                   help="set a NavA3CConfig field, e.g. --net depth2=false --net velocity_input=true "
                        "(repeatable; JSON values)")
    t.add_argument("--log-interval", metavar="SECONDS", type=float, default=None,
                   help=f"seconds per progress.csv row (default: {d['log_interval_s']})")
    t.add_argument("--checkpoint-interval", metavar="SECONDS", type=float, default=None,
                   help=f"seconds between checkpoints (default: {d['checkpoint_interval_s']})")
    t.add_argument("--eval-episodes", metavar="N", type=int, default=None,
                   help=f"final evaluation episodes (default: {d['eval_episodes']})")
    t.add_argument("--eval-greedy", action="store_const", const=True, default=None,
                   help="evaluate with the most likely action instead of sampling")
    t.add_argument("--no-progress", action="store_true", help="no progress bar (a line per log interval)")
    p.set_defaults(run=run_train)


def train_config_from_args(args: argparse.Namespace, base: dict | None = None):
    """The A3CConfig that ``mjnav train``'s options describe, over ``base`` (a saved config dict).

    Without ``base`` the options apply over the named config (``--config``, default ``mjnav``).
    """
    from mjnav.agents.nav_a3c import NavA3CConfig
    from mjnav.train import A3CConfig, named_config

    if base is not None and args.config is not None:
        raise ValueError("--config applies to a new run; a resumed run keeps its saved settings")
    d = A3CConfig.from_dict(base).to_dict() if base is not None else named_config(args.config or "mjnav")
    d.pop("config_version", None)
    for dest, name in _TRAIN_FIELDS.items():
        value = getattr(args, dest, None)
        if value is not None:
            d[name] = value
    known = {f.name for f in dataclasses.fields(A3CConfig)} - {"task", "net"}
    for key, value in args.set or ():
        if key not in known:
            raise ValueError(f"--set {key}=...: not an A3CConfig field; known: {', '.join(sorted(known))} "
                             "(the task has its own options: --task, --map, --image-size, ...)")
        d[key] = value
    task = dict(d.get("task") or {})
    for dest, name in _TRAIN_TASK_FIELDS.items():
        value = getattr(args, dest, None)
        if value is not None:
            task[name] = value
    if task.get("stage") is None:
        raise ValueError("--task is required for a new run")
    _check_map_option(task["stage"], args.map)
    if args.train_maps is not None:
        task["train_map_ids"] = maps.parse_ids(args.train_maps)
    if args.maze is not None:
        try:
            task["maze"] = Path(args.maze).read_text()
        except OSError as exc:
            raise ValueError(f"cannot read --maze {args.maze!r}: {exc.strerror}") from None
    d["task"] = task
    if args.net:
        net = dict(d.get("net") or {})
        net_fields = {f.name for f in dataclasses.fields(NavA3CConfig)}
        for key, value in args.net:
            if key not in net_fields:
                raise ValueError(f"--net {key}=...: unknown NavA3CConfig field; known: "
                                 f"{', '.join(sorted(net_fields))}")
            net[key] = value
        d["net"] = net
    try:
        return A3CConfig.from_dict(d)
    except TypeError as exc:  # A wrongly typed value reaching a dataclass check.
        raise ValueError(f"bad training option: {exc}") from None


def run_train(args: argparse.Namespace) -> int:
    """Runs ``mjnav train``; returns the exit status (0, 1 when training failed, 130 on Ctrl-C)."""
    from mjnav import train

    out = Path(args.out)
    config = train_config_from_args(args, train.read_saved_config(out) if args.resume else None)
    try:
        summary = train.train(config, out, resume=args.resume,
                              show_progress=False if args.no_progress else None)
    except (train.WorkerFailure, train.NonFiniteWeights) as exc:
        print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    if summary["interrupted"]:
        print(f"interrupted at step {summary['global_step']}; checkpoint {summary['checkpoint']} "
              f"(continue with --resume)", file=sys.stderr)
        return 130
    line = f"trained to step {summary['global_step']} in {summary['wall_time']:.0f} s; {summary['checkpoint']}"
    if "eval" in summary:
        e = summary["eval"]
        line += f"; eval reward {e['reward']:.2f}, goals {e['goals']:.2f} ({out / 'eval.json'})"
    print(line)
    return 0


def add_report(subparsers) -> None:
    """``mjnav report``: the paper's figures and tables from a suite's results directory."""
    p = subparsers.add_parser(
        "report", help="write the paper's figures and tables from a suite's results",
        description="Reads a results directory of 'mjnav suite' (preset.toml, summary.csv, "
                    "trials/ID/result.json, attention.json) and writes DIR/report/report.md "
                    "with the tables of every study beside the paper's numbers, the Figure 4 "
                    "and 5 plots and the attention strips (PNG files beside it).")
    p.add_argument("results", metavar="DIR", help="results directory of 'mjnav suite --out DIR'")
    p.add_argument("--no-attention", action="store_true",
                   help="do not draw the attention strips (each plays an episode)")
    p.set_defaults(run=run_report)


def run_report(args: argparse.Namespace) -> int:
    """Writes the report that ``mjnav report``'s arguments describe and prints where."""
    from mjnav import report

    path = report.write_report(args.results, attention=not args.no_attention)
    figures = sorted(p.name for p in path.parent.glob("*.png"))
    print(f"wrote {path} ({len(figures)} figure(s) beside it: {', '.join(figures) or 'none'})")
    return 0


def add_play(subparsers) -> None:
    """``mjnav play``: drive the agent with the keyboard in a window (needs a display)."""
    from mjnav import play

    p = subparsers.add_parser(
        "play", help="drive the agent yourself in a window (needs a display)",
        description="Opens a window with the egocentric view beside the top-down map and steps "
                    "the environment from the keyboard: one step per frame while a movement key "
                    "is held (a tap is one step).  W/Up forward, S/Down backward, A/Left and "
                    "D/Right turn, R new episode, Esc/Q quit.  Needs a display: a desktop, or "
                    "xvfb-run.")
    add_env_arguments(p)
    g = p.add_argument_group("window")
    g.add_argument("--size", type=int, default=play.DEFAULT_SIZE,
                   help="height of each view in pixels; the window is 2*size wide (default: %(default)s)")
    g.add_argument("--fps", type=float, default=None,
                   help="frames, and steps while a key is held, per second (default: real time, "
                        "12.5 at the 0.08 s control step)")
    g.add_argument("--script", default=None, help=argparse.SUPPRESS)  # Scripted keys: see mjnav.play.
    p.set_defaults(run=run_play)


def run_play(args: argparse.Namespace) -> int:
    """Runs the ``mjnav play`` window until it is closed and prints what was played."""
    from mjnav import play

    play.check_window()  # Fail before building the environment.
    keys = play.parse_script(args.script) if args.script is not None else None
    env = build_env(args)
    try:
        print(play.key_help(env.task.action_names), flush=True)
        s = play.play(env, keys=keys, size=args.size, fps=args.fps)
    finally:
        env.close()
    print(f"played {s['steps']} steps in {s['episodes']} episode(s): reward {s['total_reward']:.1f}, "
          f"{s['goals']} goal(s), {s['apples']} apple(s); the last episode at step "
          f"{s['episode_steps']}, reward {s['episode_reward']:.1f}")
    return 0


SUBCOMMANDS: tuple[Callable, ...] = (add_video, add_eval, add_train, add_suite, add_report,
                                      add_play)


def build_parser() -> argparse.ArgumentParser:
    """The ``mjnav`` parser with every subcommand of :data:`SUBCOMMANDS`."""
    parser = _Parser(prog=PROG, description="mjnav: deep RL for navigation on MuJoCo mazes.")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in SUBCOMMANDS:
        add(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Runs ``mjnav`` with ``argv`` (default: sys.argv[1:]); returns the exit status.

    0 on success, 2 for a bad argument or value, 1 when a file cannot be written or OpenGL
    cannot start, 130 on Ctrl-C; errors are one line on stderr, without a traceback.
    """
    from mjnav._gl import RenderError

    try:
        args = build_parser().parse_args(argv)
        return int(args.run(args) or 0)
    except _UsageError as exc:
        print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except ValueError as exc:
        print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except (OSError, RenderError) as exc:  # A file we cannot write, no OpenGL: not a bug here.
        print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
