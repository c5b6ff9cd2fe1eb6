"""Environment speed: mjnav's stages, the raw MuJoCo ceiling, resets, memory, and Memory Maze.

    pip install -e ".[bench]" && python benchmarks/env_speed.py [--steps 2000] \
        [--out benchmarks/results/env_speed.md --note "what else the machine was doing"]

Every figure is measured in this run, each part in its own fresh process (so memory is per
environment and one part's GL state cannot slow another): every stage and Memory Maze at 84 and
64 pixels, steps/s under random actions, the mean reset time, and the process's memory.  Ratios
compare figures of this run only.  Run it on an idle machine: a busy second core roughly halves
the rates.  ``--out`` also writes the table as Markdown, with the machine, the versions and the
load average, for ``benchmarks/results/``.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import json
import os
import platform
import subprocess
import time

import numpy as np

from common import mark, peak_rss_mb, run_part

TARGETS = {
    "steps_per_s_84": 900.0,  # mjnav at 84x84 RGB + depth, every stage
    "ratio_to_ceiling": 0.85,
    "ratio_to_memory_maze": 20.0,
    "static_reset_ms": 5.0,
    "new_map_reset_ms": 20.0,
    "memory_mb": 300.0,
}


CHUNKS = 5  # Each rate is the best of this many consecutive timed chunks of the steps.


def _rate(step, n: int, warmup: int = 100, chunks: int = CHUNKS) -> float:
    """Steps/s of ``step()``: the best of ``chunks`` consecutive chunks of ``n / chunks`` calls.

    The best, not the mean: as Python's timeit notes, slower readings are "typically not caused
    by variability in Python's speed, but by other processes interfering with your timing
    accuracy" (https://docs.python.org/3/library/timeit.html#timeit.Timer.repeat), and on a
    shared 2-core machine a burst of another process's work can halve one chunk.
    """
    for _ in range(warmup):
        step()
    size = max(1, n // chunks)
    best = 0.0
    for _ in range(chunks):
        start = time.perf_counter()
        for _ in range(size):
            step()
        best = max(best, size / (time.perf_counter() - start))
    return best


def part_mjnav(stage: str, image_size: int, steps: int, resets: int = 0) -> dict:
    """Steps/s of one stage through mjnav.suite (random actions), its mean reset time over
    ``resets`` resets, the process's peak memory, and the simulated seconds per step.

    The random-map stage draws from 1000 training maps, so nearly every reset loads a new map.
    """
    import mjnav.suite

    kwargs = {"random": 0, "image_size": image_size}
    if stage.endswith("random_map"):
        kwargs["train_map_ids"] = list(range(1, 1001))
    env = mjnav.suite.load("nav_maze", stage, kwargs)
    rng = np.random.default_rng(0)
    env.reset()
    actions = rng.integers(0, 4, size=steps + 200)
    counter = iter(actions)

    def step():
        if env.step(int(next(counter))).last():
            env.reset()

    out = {"steps_per_s": _rate(step, steps), "sim_s_per_step": env.control_timestep()}
    if resets:
        start = time.perf_counter()
        for _ in range(resets):
            env.reset()
        out["reset_ms"] = (time.perf_counter() - start) / resets * 1000
    out["peak_mb"] = peak_rss_mb()
    return out


def part_ceiling(image_size: int, steps: int) -> dict:
    """The ceiling: raw MuJoCo on the same model and the same random actions as the stages.

    Per step: set the servo targets, mj_step x n_sub_steps, one render pass, RGB + depth read;
    no dm_control, no task logic, no observation assembly.
    """
    import importlib
    import os

    import mujoco

    import mjnav.suite
    from mjnav.world.geometry import GEOMETRY

    env = mjnav.suite.load("nav_maze", "static_goal_static_spawn_static_map",
                           {"random": 0, "image_size": image_size})
    env.reset()
    model, data = env.physics.model.ptr, env.physics.data.ptr
    table = env.task._action_table * env.task._speeds
    gl = importlib.import_module(f"mujoco.{os.environ['MUJOCO_GL']}").GLContext(image_size, image_size)
    gl.make_current()
    model.vis.global_.offwidth = model.vis.global_.offheight = image_size
    con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
    mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
    scene, cam, opt = mujoco.MjvScene(model, 1000), mujoco.MjvCamera(), mujoco.MjvOption()
    cam.type, cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, env.task._maze_model.eye_camera
    opt.geomgroup[3] = opt.geomgroup[5] = 0  # The agent's body and sunk walls, as in the env.
    rect = mujoco.MjrRect(0, 0, image_size, image_size)
    rgb = np.empty((image_size, image_size, 3), np.uint8)
    depth = np.empty((image_size, image_size), np.float32)
    actions = iter(np.random.default_rng(0).integers(0, 4, size=steps + 200))

    def step():
        data.ctrl[:] = table[next(actions)]
        mujoco.mj_step(model, data, GEOMETRY.n_sub_steps)
        mujoco.mjv_updateScene(model, data, opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL, scene)
        mujoco.mjr_render(rect, scene, con)
        mujoco.mjr_readPixels(rgb, depth, rect, con)

    rate = _rate(step, steps)
    con.free()
    gl.free()
    env.close()
    return {"steps_per_s": rate}


def part_memory_maze(image_size: int, steps: int, resets: int = 3) -> dict:
    """Memory Maze 1.0.3, 9x9 (``memory_maze_9x9`` at ``image_size``; its default is 64): steps/s,
    the first reset, the mean of ``resets`` further resets (each a new maze), peak memory, and the
    simulated seconds per step."""
    import mjnav  # noqa: F401  (same GL backend choice: MUJOCO_GL=egl, LP_NUM_THREADS=0)
    from memory_maze import tasks

    env = tasks.memory_maze_9x9(camera_resolution=image_size)
    start = time.perf_counter()
    env.reset()
    first_reset_s = time.perf_counter() - start
    rng = np.random.default_rng(0)
    rate = _rate(lambda: env.step(int(rng.integers(6))), steps, warmup=20)
    start = time.perf_counter()
    for _ in range(resets):
        env.reset()
    reset_s = (time.perf_counter() - start) / resets
    return {"steps_per_s": rate, "first_reset_ms": first_reset_s * 1000,
            "reset_ms": reset_s * 1000, "peak_mb": peak_rss_mb(),
            "sim_s_per_step": env.control_timestep()}


STATIC, NEW_MAP = "static_goal_static_spawn_static_map", "random_goal_random_spawn_random_map"
MM_NAME = "Memory Maze 1.0.3 (memory_maze_9x9)"
MM_RESETS = 3  # Timed Memory Maze resets after the first: each takes seconds.


def _versions() -> str:
    names = ("mujoco", "dm-control", "memory-maze", "numpy")
    found = []
    for name in names:
        try:
            found.append(f"{name} {importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            pass
    return ", ".join([f"Python {platform.python_version()}", *found])


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def markdown(rows: dict, theirs: dict | None, ceiling: float, conditions: dict) -> str:
    """The results as a Markdown page: the table, the ceiling, the ratios, the conditions.

    ``rows`` maps a stage to ``{84: part_mjnav result, 64: ...}``; ``theirs`` maps the image
    sizes to :func:`part_memory_maze` results (None when Memory Maze is not installed);
    ``conditions`` holds the command, the machine, the versions, the load and the counts.
    """
    lines = ["# Environment speed: mjnav beside Memory Maze", "",
             f"Regenerate with `{conditions['command']}` (this run took "
             f"{conditions['elapsed_s'] / 60:.1f} min).", "",
             f"Measured {conditions['date']} on {conditions['cpu']} ({conditions['cores']} cores), "
             f"{conditions['versions']}; MUJOCO_GL={conditions['gl']} "
             f"(LP_NUM_THREADS={conditions['lp_threads']}).  Load average (1 min) "
             f"{conditions['load_start']:.2f} at the start, {conditions['load_end']:.2f} at the end.",
             ""]
    if conditions.get("note"):
        lines += [f"**Conditions:** {conditions['note']}", ""]
    lines += ["One environment per fresh process, random actions, one 9x9 maze.  mjnav renders RGB "
              "and depth from the agent's camera on every step; Memory Maze renders RGB.  Reset: the "
              f"mean over {conditions['resets']} resets for mjnav (the random-map stage loads a new "
              f"map on nearly every reset), over {conditions['mm_resets']} for Memory Maze (each a "
              "new maze; its first reset is given apart).  Reset and memory "
              "are those of the 84 px process; memory is its peak resident set (ru_maxrss).  "
              f"Steps/s: the best of {CHUNKS} consecutive chunks of the {conditions['steps']} "
              f"timed steps for mjnav, of the {conditions['mm_steps']} for Memory Maze (the best, as "
              "Python's timeit advises, since other processes only ever slow a chunk down).", "",
              "| environment | steps/s, 84 px | steps/s, 64 px | reset (ms) | peak RSS (MB) "
              "| simulated s per step |",
              "|---|---:|---:|---:|---:|---:|"]
    for stage, by_size in rows.items():
        r84, r64 = by_size[84], by_size[64]
        lines.append(f"| mjnav `{stage}` | {r84['steps_per_s']:.0f} | {r64['steps_per_s']:.0f} | "
                     f"{r84['reset_ms']:.2f} | {r84['peak_mb']:.0f} | {r84['sim_s_per_step']:g} |")
    if theirs:
        t84, t64 = theirs[84], theirs[64]
        lines.append(f"| {MM_NAME} | {t84['steps_per_s']:.1f} | {t64['steps_per_s']:.1f} | "
                     f"{t84['reset_ms']:.0f} (first {t84['first_reset_ms']:.0f}) | "
                     f"{t84['peak_mb']:.0f} | {t84['sim_s_per_step']:g} |")
    lines += ["", f"Raw MuJoCo ceiling at 84 px (the same model and actions: mj_step and one RGB + "
              f"depth pass, no dm_control or task logic): {ceiling:.0f} steps/s.", ""]
    if theirs:
        for size in (84, 64):
            ours = np.mean([by_size[size]["steps_per_s"] for by_size in rows.values()])
            lines.append(f"* {size} px: mjnav (mean of the stages) / Memory Maze = "
                         f"{ours / theirs[size]['steps_per_s']:.1f}x in steps/s.")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    """Runs every part in a fresh process and prints one table (and writes it with ``--out``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="timed steps per stage")
    parser.add_argument("--mm-steps", type=int, default=300, help="timed Memory Maze steps")
    parser.add_argument("--resets", type=int, default=100, help="timed resets per stage")
    parser.add_argument("--out", help="also write the results as Markdown to this file")
    parser.add_argument("--note", default="", help="what else the machine was doing (for --out)")
    parser.add_argument("--part", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.part:
        name, *rest = args.part
        func = {"mjnav": part_mjnav, "ceiling": part_ceiling, "memory_maze": part_memory_maze}[name]
        typed = [int(x) if x.isdigit() else x for x in rest]
        print(json.dumps(func(*typed)))
        return

    import mjnav.suite

    started, load_start = time.perf_counter(), os.getloadavg()[0]
    print(f"mjnav env speed, {args.steps} steps per stage (each part in a fresh process); "
          f"load average {load_start:.2f}")
    ceiling = run_part(__file__, "ceiling", 84, args.steps)["steps_per_s"]
    print(f"\nraw MuJoCo ceiling (same model and actions, step + one RGB+depth pass), 84x84: "
          f"{ceiling:.0f} steps/s")
    print(f"\n{'stage (RGB + depth)':42s} {'84 px/s':>8s} {'/ceiling':>8s} {'64 px/s':>8s} "
          f"{'reset ms':>8s} {'peak MB':>8s}")
    rows = {}
    for _, stage in mjnav.suite.ALL_TASKS:
        by_size = {84: run_part(__file__, "mjnav", stage, 84, args.steps, args.resets),
                   64: run_part(__file__, "mjnav", stage, 64, args.steps)}
        rows[stage] = by_size
        r = by_size[84]
        ok = r["steps_per_s"] >= TARGETS["steps_per_s_84"] and \
            r["steps_per_s"] / ceiling >= TARGETS["ratio_to_ceiling"]
        print(f"{stage:42s} {r['steps_per_s']:8.0f} {r['steps_per_s'] / ceiling:8.2f} "
              f"{by_size[64]['steps_per_s']:8.0f} {r['reset_ms']:8.2f} {r['peak_mb']:8.0f}  "
              f"{mark(ok)}")
    static_ms, new_map_ms = rows[STATIC][84]["reset_ms"], rows[NEW_MAP][84]["reset_ms"]
    print(f"\nreset, static map:   {static_ms:6.2f} ms  "
          f"{mark(static_ms <= TARGETS['static_reset_ms'])} (target <= 5 ms)")
    print(f"reset, new map:      {new_map_ms:6.2f} ms  "
          f"{mark(new_map_ms <= TARGETS['new_map_reset_ms'])} (target <= 20 ms)")
    peak = max(r[84]["peak_mb"] for r in rows.values())
    print(f"peak memory, one env per process: {peak:.0f} MB  "
          f"{mark(peak <= TARGETS['memory_mb'])} (target <= 300 MB)")

    theirs = None
    try:
        theirs = {size: run_part(__file__, "memory_maze", size, args.mm_steps, MM_RESETS)
                  for size in (84, 64)}
    except subprocess.CalledProcessError as exc:
        print(f"\nMemory Maze not measured ({exc.stderr.strip().splitlines()[-1]}); "
              "pip install -e '.[bench]'")
    if theirs:
        ours = rows["random_goal_random_spawn_static_map"]
        print(f"\n{'9x9, steps/s':42s} {'84 px':>8s} {'64 px':>8s} {'reset ms':>9s} "
              f"{'peak MB':>8s}")
        for name, by_size in (("mjnav (random goal, random spawn)", ours), (MM_NAME, theirs)):
            print(f"{name:42s} {by_size[84]['steps_per_s']:8.1f} {by_size[64]['steps_per_s']:8.1f} "
                  f"{by_size[84]['reset_ms']:9.1f} {by_size[84]['peak_mb']:8.0f}")
        ratio = ours[64]["steps_per_s"] / theirs[64]["steps_per_s"]
        print(f"ratio mjnav / Memory Maze at 64 px: {ratio:.1f}x  "
              f"{mark(ratio >= TARGETS['ratio_to_memory_maze'])} (target >= 20x)")
    if args.out:
        conditions = {"date": datetime.date.today().isoformat(), "cpu": _cpu(),
                      "cores": os.cpu_count(), "versions": _versions(),
                      "gl": os.environ.get("MUJOCO_GL", "egl"),
                      "lp_threads": os.environ.get("LP_NUM_THREADS", "0"),
                      "load_start": load_start, "load_end": os.getloadavg()[0], "note": args.note,
                      "elapsed_s": time.perf_counter() - started, "steps": args.steps,
                      "mm_steps": args.mm_steps, "resets": args.resets, "mm_resets": MM_RESETS}
        counts = [f"--{name.replace('_', '-')} {getattr(args, name)}"
                  for name in ("steps", "mm_steps", "resets")
                  if getattr(args, name) != parser.get_default(name)]
        conditions["command"] = " ".join(['pip install -e ".[bench]" &&',
                                          "python benchmarks/env_speed.py", *counts,
                                          "--out", args.out])
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            f.write(markdown(rows, theirs, ceiling, conditions))
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
