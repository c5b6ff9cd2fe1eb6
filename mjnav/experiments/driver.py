"""The suite's driver: runs a preset's unfinished trials on a backend and keeps the results."""

from __future__ import annotations

import json
import math
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from mjnav.experiments.grid import Trial, check_trials, expand, texture_label
from mjnav.experiments.preset import Preset, load_preset, parse_preset
from mjnav.experiments.results import (ATTENTION_FILE, LOG_FILE, PRESET_FILE, RESULT_FILE,
                                       SUMMARY_FILE, TRIAL_LOG, TRIALS_DIR, read_result, trial_dir,
                                       write_summary)
from mjnav.files import DirectoryLock, atomic_write_text
from mjnav.processes import sigterm_as_interrupt


def claim_root(root, preset: Preset) -> None:
    """Makes ``root`` this preset's results directory, or refuses (ValueError) one that holds
    another preset's study (the execution-only keys ``max_retries``, ``name`` and
    ``description`` may differ)."""
    root = Path(root)
    saved = root / PRESET_FILE
    if saved.exists():
        try:
            existing = parse_preset(saved.read_text(), name=str(saved))
        except ValueError as exc:
            raise ValueError(f"{root} holds an unreadable {PRESET_FILE} ({exc}); use another "
                             "--out") from None
        old, new = existing.study_dict(), preset.study_dict()
        if old != new:
            differ = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            raise ValueError(f"{root} holds the results of another preset (its {PRESET_FILE} "
                             f"differs in: {', '.join(differ)}); use another --out, or the "
                             f"same preset to resume")
        if saved.read_text() == preset.source:
            return
    elif (root / TRIALS_DIR).exists():
        raise ValueError(f"{root} holds trials but no {PRESET_FILE}; use another --out")
    atomic_write_text(saved, preset.source)


@dataclass
class SuiteReport:
    """What :func:`run_suite` returns: every trial's latest result and all finished rows."""

    root: Path
    trials: list[Trial]
    results: dict[str, dict]    # trial id -> its result.json (absent: never finished here).
    rows: list[dict]

    @property
    def not_done(self) -> list[str]:
        """Ids of the trials that have not finished: their latest attempt failed (or none ran)."""
        return [t.id for t in self.trials
                if self.results.get(t.id, {}).get("status") != "done"]


def _clock(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f}s"
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s" if m else f"{s}s"


def _write_outputs(root: Path, trials: Sequence[Trial], results: dict[str, dict]) -> list[dict]:
    rows = [row for t in trials if results.get(t.id, {}).get("status") == "done"
            for row in results[t.id]["rows"]]
    write_summary(root / SUMMARY_FILE, rows)
    strips = [{**strip, "trial_id": t.id, "image_size": t.train.image_size,
               "episode_steps": t.train.episode_steps}
              for t in trials if t.attention and results.get(t.id, {}).get("status") == "done"
              for strip in results[t.id]["attention"]]
    if any(t.attention for t in trials):
        atomic_write_text(root / ATTENTION_FILE, json.dumps(
            {"note": "checkpoint paths are relative to this directory", "strips": strips},
            indent=2) + "\n")
    return rows


def run_suite(preset, root, backend, log: Callable[[str], None] | None = None) -> SuiteReport:
    """Runs every trial of ``preset`` (a :class:`Preset`, a shipped name or a TOML path) that has
    not finished in ``root``; returns the :class:`SuiteReport`.

    ``backend``: a :mod:`mjnav.backends` backend, e.g. ``LocalBackend()`` (the backends sit above
    this module and call :func:`run_trial`).  ``log``: where the progress lines go besides ``suite.log``
    (default: stdout).  A failed trial is run again, up to ``max_retries`` times in this call.
    Ctrl-C or SIGTERM stops the running trials (they keep their checkpoints and episodes) and
    raises KeyboardInterrupt; the same call again resumes.  A second process running a suite into
    ``root`` is refused (:class:`mjnav.files.DirectoryLocked`, naming the holder's pid).
    """
    preset = preset if isinstance(preset, Preset) else load_preset(preset)
    root = Path(root).resolve()
    trials = expand(preset)
    check_trials(trials)
    with DirectoryLock(root, f"suite {preset.name}"), sigterm_as_interrupt():
        claim_root(root, preset)
        return _run_trials(preset, root, trials, backend, log)


def _run_trials(preset: Preset, root: Path, trials: list[Trial], backend, log) -> SuiteReport:
    log_file = open(root / LOG_FILE, "a", buffering=1)
    say = log or (lambda line: print(line, flush=True))

    def emit(line: str) -> None:
        line = f"[{time.strftime('%H:%M:%S')}] {line}"
        say(line)
        log_file.write(line + "\n")

    results = {t.id: r for t in trials if (r := read_result(root, t.id)) is not None}
    todo = deque(t for t in trials if results.get(t.id, {}).get("status") != "done")
    total = len(trials)
    count = lambda status: sum(1 for r in results.values() if r.get("status") == status)  # noqa: E731
    tries_now: dict[str, int] = {}
    start = time.monotonic()
    try:
        backend.open(list(todo))
        emit(f"suite {preset.name!r}: {total} trials, {total - len(todo)} already done, "
             f"{len(todo)} to run; backend {backend.describe()}; results in {root}")
        while todo or backend.running():
            while todo and backend.has_room(todo[0]):
                trial = todo.popleft()
                tries_now[trial.id] = tries_now.get(trial.id, 0) + 1
                attempt = results.get(trial.id, {}).get("attempts", 0) + 1
                emit(f"start {trial.id} (attempt {attempt}; {', '.join(trial.studies)}; "
                     f"{trial.cpus} cpus)")
                backend.submit(trial, root)
            trial, result = backend.next_result()
            attempts = results.get(trial.id, {}).get("attempts", 0) + 1
            if result["status"] == "interrupted":
                result["status"] = "failed"
            record = {"trial_id": trial.id, "status": result["status"], "attempts": attempts,
                      "elapsed_s": result.get("elapsed_s"), "error": result.get("error"),
                      "agent": trial.agent, "studies": list(trial.studies),
                      "checkpoint": result.get("checkpoint"),
                      "attention": result.get("attention", []), "rows": result.get("rows", []),
                      "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
                      "backend": backend.describe(), "spec": trial.spec()}
            atomic_write_text(trial_dir(root, trial.id) / RESULT_FILE,
                              json.dumps(record, indent=2) + "\n")
            results[trial.id] = record
            _write_outputs(root, trials, results)
            progress = (f"{count('done')}/{total} done, {count('failed')} failed, "
                        f"{backend.running()} running, {len(todo)} queued; "
                        f"elapsed {_clock(time.monotonic() - start)}")
            if record["status"] == "done":
                emit(f"done {trial.id} in {_clock(record['elapsed_s'] or 0)} - {progress}")
            else:
                last = (record["error"] or "").strip().splitlines()[-1:] or ["?"]
                retry = tries_now[trial.id] <= preset.max_retries
                emit(f"FAILED {trial.id} after {_clock(record['elapsed_s'] or 0)}: {last[0]} "
                     f"(log: {trial_dir(root, trial.id) / TRIAL_LOG}) - "
                     f"{'will retry' if retry else 'no retries left'} - {progress}")
                if retry:
                    todo.append(trial)
    except BaseException:
        emit("stopping: the running trials are stopped; rerun the same command to resume")
        backend.close(cancel=True)
        log_file.close()
        raise
    backend.close(cancel=False)
    rows = _write_outputs(root, trials, results)
    emit(f"suite {preset.name!r} finished in {_clock(time.monotonic() - start)}: "
         f"{count('done')}/{total} trials done, {total - count('done')} not; {root / SUMMARY_FILE}")
    log_file.close()
    return SuiteReport(root, trials, results, rows)


def _mean(values) -> float:
    values = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return sum(values) / len(values) if values else math.nan


def _group(row: dict) -> str:
    if row["study"] == "stages":
        return f"stage {row['stage']}" + (f" ({row['train_maps']} maps)" if row["stage"] == 5
                                          and row["train_maps"] else "")
    if row["study"] == "unseen":
        k = f"K={row['train_maps']} " if row["train_maps"] else ""
        return f"{k}textures {texture_label(bool(row['random_textures']))} apples {row['apple_prob']:g}"
    if row["study"] == "planning":
        return f"{row['planning_map']} {row['planning_side']}"
    return row["eval_label"]


def format_report(rows: Sequence[dict]) -> str:
    """A plain-text table: per study, group (stage, K and variant, planning map and side) and
    agent, the mean over maps of reward, goals, latency 1:>1, distance inefficiency and
    shortest-path rate (the paper's tables)."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["study"], _group(row), row["agent"]), []).append(row)
    header = ("study", "group", "agent", "maps", "reward", "goals", "latency", "DI", "SPR")
    fmt = lambda v: "-" if math.isnan(v) else f"{v:.2f}"  # noqa: E731
    table = [header] + [
        (study, group, agent, str(len(rs)), fmt(_mean(r["reward"] for r in rs)),
         fmt(_mean(r["goals"] for r in rs)), fmt(_mean(r["latency"] for r in rs)),
         fmt(_mean(r["di"] for r in rs)), fmt(_mean(r["shortest_path_rate"] for r in rs)))
        for (study, group, agent), rs in groups.items()]
    widths = [max(len(line[i]) for line in table) for i in range(len(header))]
    return "\n".join("  ".join(c.rjust(w) if i >= 3 else c.ljust(w)
                               for i, (c, w) in enumerate(zip(line, widths))).rstrip()
                     for line in table)
