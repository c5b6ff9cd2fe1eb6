"""report.md: the run's header and one section per study, each with its tables and figures."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

from mjnav import aggregates, experiments, paper
from mjnav.experiments import (ATTENTION_FILE, LEARNER, PRESET_FILE, STAGES,
                               SUMMARY_FILE, TRIALS_DIR)
from mjnav.files import atomic_write_text
from mjnav.report.figures import (FIG_STAGES, FIG_TRAINING, FIG_UNSEEN, STRIP_SCALE, figure_stages,
                                  figure_strip, figure_training, figure_unseen)
from mjnav.report.results import Results, load_results
from mjnav.report.tables import (PAPER_AGENT, PAPER_VARIANT, agent_order, episodes_label, fmt, fmt_ci,
                                 fmt_pm, group_by, map_mean, map_median, md_table, model_label,
                                 pooled, steps_label, variant_label, variant_of)

REPORT_DIR, REPORT_FILE = "report", "report.md"
STRIP_STEPS, STRIP_EVERY = 160, 20   # Attention strips: 8 frames, every 20 steps.


def _header(res: Results) -> list[str]:
    p = res.preset
    done = sum(1 for t in res.trials if res.status.get(t.id, {}).get("status") == "done")
    failed = [t.id for t in res.trials if res.status.get(t.id, {}).get("status") == "failed"]
    lines = [f"# Results: preset `{p.name}`", ""]
    if p.description:
        lines += [f"> {p.description}", ""]
    lines += [
        f"Results directory: `{res.root}`.", "",
        f"* Agent: `{p.agent}`"
        + (" (NavA3C+D1D2L trained with A3C)" if p.agent == LEARNER else " (evaluated only)")
        + f"; baselines: {', '.join(f'`{b}`' for b in p.baselines) or 'none'}; seeds: "
        + ", ".join(map(str, p.seeds)) + ".",
        f"* Budget: {p.train.steps:,} agent steps per static-map model (stages 1-4), "
        f"{p.train.random_map_steps:,} per random-map model (stage 5, unseen maps, planning); "
        f"training with apples p={p.train.apple_prob:g}, random textures "
        f"{fmt(p.train.random_textures)}; {p.workers} worker(s).",
        f"* Evaluation: {p.eval.episodes} episode(s) per map of {p.episode_steps} steps, "
        f"{p.image_size}x{p.image_size} RGB; studies 1 and 3 with apples p={p.eval.apple_prob:g}, "
        f"random textures {fmt(p.eval.random_textures)}.",
        f"* Trials: {done} of {len(res.trials)} done, {len(failed)} failed, "
        f"{len(res.trials) - done - len(failed)} not run yet; {len(res.rows)} rows "
        f"(`{SUMMARY_FILE}`).",
    ]
    for tid in failed:
        err = (res.status[tid].get("error") or "").strip().splitlines()[-1:] or ["?"]
        lines.append(f"  * failed: `{tid}`: {err[0]}")
    lines += ["", f"The paper's numbers ({PAPER_AGENT}): {paper.results()['source']}", "",
              "Aggregates over maps are means over the episodes where a metric is defined, ± the "
              "std of those episodes; latency 1:>1 is the paper's ratio of means "
              "(`latency_rom`), averaged over maps; `latency` is the mean of per-episode "
              "ratios. DI is the distance inefficiency with grid geodesics, DI (Manhattan) the "
              "paper's approximation.", ""]
    return lines


def _skip_note(res: Results, study: str, table: str) -> str | None:
    """Why a study is skipped, or None when it has rows."""
    if getattr(res.preset, study) is None:
        return f"*Skipped: the preset has no `[{table}]` study.*"
    if not res.study_rows(study):
        trials = res.trials_of(study)
        done = sum(1 for t in trials if res.status.get(t.id, {}).get("status") == "done")
        return (f"*Skipped: no finished rows yet ({done} of {len(trials)} trials of this study "
                f"done).*")
    return None


def _study_intro(res: Results, rows: Sequence[dict], what: str) -> str:
    agents = agent_order(rows)
    return (f"{what} Agents: {', '.join(f'`{a}`' for a in agents)}; training budget (agent "
            f"steps, from `{PRESET_FILE}`): {steps_label(rows)}; {episodes_label(rows)} episode(s) of "
            f"{res.preset.episode_steps} steps per map.")


def _metric_cells(rs: Sequence[dict]) -> list[str]:
    """One agent's cells shared by the study 1 and 2 tables: train steps, maps, episodes per
    map, reward, goals, latency 1:>1, latency (per episode), DI."""
    return [steps_label(rs), str(len({(r["map_id"], r["seed"]) for r in rs})), episodes_label(rs),
            fmt_pm(*pooled(rs, "reward")[:2]), fmt_pm(*pooled(rs, "goals")[:2]),
            fmt(map_mean(rs, "latency_rom")), fmt_pm(*pooled(rs, "latency")[:2]),
            fmt_pm(*pooled(rs, "di")[:2])]


def _stage_row(label: str, rs: Sequence[dict]) -> list[str]:
    return ([label] + _metric_cells(rs)
            + [fmt(map_median(rs, "di_manhattan")), fmt_pm(*pooled(rs, "spl")[:2])])


def _section_stages(res: Results, out: Path, figures: list[str]) -> list[str]:
    lines = ["## Study 1: the five stages (Figure 4)", ""]
    note = _skip_note(res, "stages", "stages")
    if note:
        return lines + [note, ""]
    rows = res.study_rows("stages")
    s = res.preset.stages
    lines += [_study_intro(res, rows, f"Each stage on maps {', '.join(map(str, s.maps))} of "
                           f"`{s.map_set}`; stages 1-4 train one model per map, stage 5 one model "
                           f"on the first {s.random_map_train_maps} maps."), ""]
    ref = paper.results()["stages"]
    header = ("Stage", "Agent", "Train steps", "Maps", "Episodes/map", "Reward", "Goals",
              "Latency 1:>1", "Latency (per episode)", "DI", "DI (Manhattan), median of maps",
              "SPL")
    table = []
    by_stage = group_by(rows, lambda r: r["stage"])
    for stage in sorted(by_stage):
        name = STAGES[stage - 1]
        if name in ref:
            p = ref[name]
            table.append([stage, PAPER_AGENT, "–", 10, 100, fmt(p["reward"]), fmt(p["goals"]),
                          fmt(p["latency"]), "–", "–", fmt(p["di_median"]), "–"])
        for agent in agent_order(by_stage[stage]):
            rs = [r for r in by_stage[stage] if r["agent"] == agent]
            table.append([stage] + _stage_row(agent, rs))
    lines += ["Per stage (all maps):", "", md_table(header, table), ""]
    lines += _aggregate_lines(
        res, [([stage], by_stage[stage], ref.get(STAGES[stage - 1], {}).get("reward", math.nan))
              for stage in sorted(by_stage)], ("Stage",))

    per_map = []
    for stage in sorted(by_stage):
        order = agent_order(rows)
        for r in sorted(by_stage[stage],
                        key=lambda r: (r["map_id"], order.index(r["agent"]), r["seed"])):
            per_map.append([stage, r["map_id"], r["agent"], r["seed"], steps_label([r]),
                            r["episodes"], fmt_pm(r["reward"], r["reward_std"]),
                            fmt_pm(r["goals"], r["goals_std"]),
                            fmt_ci(r["latency_rom"], r.get("latency_rom_low"), r.get("latency_rom_high")),
                            fmt_pm(r["di"], r["di_std"]),
                            fmt_pm(r["di_manhattan"], r["di_manhattan_std"]),
                            fmt_pm(r["spl"], r["spl_std"])])
    lines += ["Per map (the bars of Figure 4):", "",
              md_table(("Stage", "Map", "Agent", "Seed", "Train steps", "Episodes", "Reward",
                        "Goals", "Latency 1:>1 [95% CI]", "DI", "DI (Manhattan)", "SPL"), per_map), ""]
    figure_stages(rows, by_stage, ref, out / FIG_STAGES)
    figures.append(FIG_STAGES)
    lines += [f"![Figure 4: per map and stage]({FIG_STAGES})", "",
              f"*{FIG_STAGES}: per stage (columns) and map (x), the mean reward, latency 1:>1 "
              f"(ratio of means) and DI (Manhattan) of each agent, ± the std over episodes; "
              f"dashed: the paper's value for the stage (DI: its median).*", ""]
    return lines


def _aggregate_lines(res: Results, groups: list[tuple[list, list[dict], float]],
                     lead: Sequence[str]) -> list[str]:
    """The reward aggregated over maps: IQM, mean and median with rliable's intervals.

    ``groups``: ``(leading cells, rows, the paper's mean)``, one per table group (a stage, or
    a K and variant); each agent of a group's rows gets a line; ``lead`` names the cells.
    """
    table = []
    for seed, (cells, rows, paper_mean) in enumerate(groups):
        agents = agent_order(rows)
        scores = {a: aggregates.episode_scores(res.root, [r for r in rows if r["agent"] == a])
                  for a in agents}
        estimates = aggregates.interval_estimates(scores, seed=seed)
        for agent in agents:
            e = estimates[agent]
            table.append(list(cells) + [agent, scores[agent].shape[1], scores[agent].shape[0]]
                         + [f"{fmt(p)} [{fmt(lo)}, {fmt(hi)}]" for p, lo, hi in
                            (e[name] for name in aggregates.AGGREGATES)] + [fmt(paper_mean)])
    return ["Reward aggregated over maps, with 95% stratified-bootstrap intervals (episodes "
            "resampled within each map; rliable, Agarwal et al. 2021).  The IQM is the mean of "
            "the middle half of all episodes' rewards; mean and median are of the per-map means, "
            "as the paper reports them:", "",
            md_table((*lead, "Agent", "Maps", "Episodes per map", "IQM", "Mean of maps",
                      "Median of maps", "Paper: mean of maps"), table), ""]


def _section_unseen(res: Results, out: Path, figures: list[str]) -> list[str]:
    lines = ["## Study 2: unseen maps, training maps K, textures and apples (Figure 5)", ""]
    note = _skip_note(res, "unseen", "unseen")
    if note:
        return lines + [note, ""]
    rows = res.study_rows("unseen")
    u = res.preset.unseen
    lines += [_study_intro(res, rows, f"Random-map models trained on the first K maps of "
                           f"`{u.train_map_set}` (K = {', '.join(map(str, u.train_map_counts))}), "
                           f"evaluated on {len(u.test_maps)} held-out map(s) of "
                           f"`{u.test_map_set}`; the baselines are not trained (K = –)."), ""]
    ref = paper.results()["unseen_maps"]
    header = ("K", "Variant", "Agent", "Train steps", "Maps", "Episodes/map", "Reward", "Goals",
              "Latency 1:>1", "Latency (per episode)", "DI", "DI (Manhattan)")
    table = []
    groups = group_by(rows, lambda r: (r["train_maps"] if r["agent"] == LEARNER else None,
                                        variant_of(r)))
    keys = sorted(groups, key=lambda k: (k[0] is None, k[0] or 0, not k[1][0], k[1][1]))
    shown_paper = set()
    for k, variant in keys:
        if k is not None and str(k) in ref and k not in shown_paper:
            p = ref[str(k)]
            shown_paper.add(k)
            table.append([k, variant_label(PAPER_VARIANT), PAPER_AGENT, "–", 100, 100,
                          fmt(p["reward"]), fmt(p["goals"]), fmt(p["latency"]), "–", "–",
                          fmt(p["di"])])
        for agent in agent_order(groups[(k, variant)]):
            rs = [r for r in groups[(k, variant)] if r["agent"] == agent]
            table.append([fmt(k), variant_label(variant), agent] + _metric_cells(rs)
                         + [fmt_pm(*pooled(rs, "di_manhattan")[:2])])
    missing = [k for k in ref if k.isdigit() and int(k) not in shown_paper]
    lines += [md_table(header, table), ""]
    lines += _aggregate_lines(
        res, [([fmt(k), variant_label(variant)], groups[(k, variant)],
               ref[str(k)]["reward"] if k is not None and str(k) in ref and variant == PAPER_VARIANT
               else math.nan) for k, variant in keys], ("K", "Variant"))
    if missing:
        lines += [f"The paper also reports K = {', '.join(missing)} (textures on, apples off): "
                  + "; ".join(f"K={k}: reward {fmt(ref[k]['reward'])}, latency "
                              f"{fmt(ref[k]['latency'])}, DI {fmt(ref[k]['di'])}" for k in missing)
                  + ".", ""]
    figure_unseen(rows, ref, out / FIG_UNSEEN)
    figures.append(FIG_UNSEEN)
    lines += [f"![Figure 5: training maps K]({FIG_UNSEEN})", "",
              f"*{FIG_UNSEEN}: against K, the learner's mean over the held-out maps per "
              f"variant (± the std over episodes), the baselines' values in the "
              f"{variant_label(PAPER_VARIANT)} variant (or the first there is) as dotted "
              f"lines, the paper's curve ({variant_label(PAPER_VARIANT)}) dashed.*", ""]
    return lines


def _section_planning(res: Results) -> list[str]:
    lines = ["## Study 3: planning maps", ""]
    note = _skip_note(res, "planning", "planning")
    if note:
        return lines + [note, ""]
    rows = res.study_rows("planning")
    pl = res.preset.planning
    lines += [_study_intro(res, rows, f"The random-map model trained on {pl.train_maps} maps of "
                           f"`{pl.train_map_set}`, on two-branch maps of `{pl.map_set}` with the "
                           f"goal on the left or the right branch; the shortest-path rate is the "
                           f"fraction of post-discovery segments that stay on a shortest path "
                           f"(n: segments)."), ""]
    ref = paper.results()["planning_maps"]
    table = []
    by_map = group_by(rows, lambda r: r["planning_map"])
    for name in [m.name for m in pl.maps if m.name in by_map]:
        p = ref.get(name.lower())
        if p is not None:
            table.append([name, "both", PAPER_AGENT, "–", 100, "–",
                          fmt_pm(p["shortest_path_rate"], p["std"] if p["std"] is not None
                                 else math.nan)])
        for agent in agent_order(by_map[name]):
            ars = [r for r in by_map[name] if r["agent"] == agent]
            for side in [s for s in experiments.SIDES if any(r["planning_side"] == s for r in ars)]:
                rs = [r for r in ars if r["planning_side"] == side]
                mean, std, n = pooled(rs, "shortest_path_rate")
                table.append([name, side, agent, steps_label(rs), episodes_label(rs), n, fmt_pm(mean, std)])
            mean, std, n = pooled(ars, "shortest_path_rate")
            table.append([name, "both", agent, steps_label(ars), episodes_label(ars), n, fmt_pm(mean, std)])
    lines += [md_table(("Map", "Goal side", "Agent", "Train steps", "Episodes", "n",
                        "Shortest-path rate"), table), ""]
    return lines


def _attention_jobs(res: Results) -> list[dict]:
    """The strips to draw: each recorded one, plus one unseen map per checkpoint."""
    u = res.preset.unseen
    unseen_set, unseen_map = (u.test_map_set, u.test_maps[0]) if u else ("09x09-testing", 1)
    jobs, seen = [], set()
    for s in res.strips:
        jobs.append({**s, "extra": False})
        if s["checkpoint"] in seen or (s["map_set"], s["map_id"]) == (unseen_set, unseen_map):
            continue
        seen.add(s["checkpoint"])
        jobs.append({**s, "label": f"{s['label']}-unseen-{unseen_set}-{unseen_map}",
                     "map_set": unseen_set, "map_id": unseen_map, "extra": True})
    return jobs


def _slug(text: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9._-]+", "_", text)


def _section_attention(res: Results, out: Path, figures: list[str], draw: bool) -> list[str]:
    lines = ["## Study 4: attention heat maps (Figure 6)", ""]
    if res.preset.attention is None:
        return lines + ["*Skipped: the preset has no `[attention]` study.*", ""]
    if not res.strips:
        return lines + ["*Skipped: no attention strip is recorded yet (its training trial has "
                        f"not finished; `{ATTENTION_FILE}` lists none).*", ""]
    if not draw:
        return lines + ["*Skipped: attention strips not drawn (--no-attention).*", ""]
    from mjnav import attention
    from mjnav.suite import TaskSpec

    lines += ["Each strip: one episode of the trained agent (actions sampled, seed 0); top row "
              f"every {STRIP_EVERY}th frame, bottom row the frame times its attention map: the "
              "absolute gradient of the step's actor-critic loss with respect to the input "
              "image, summed over colour channels, each image's maximum scaled to 1 "
              "(`mjnav.attention`).", ""]
    for job in _attention_jobs(res):
        ckpt = res.root / job["checkpoint"]
        what = (f"`{job['label']}`: checkpoint `{job['checkpoint']}` (trial `{job['trial_id']}`"
                + _train_note(res, job["trial_id"]) + f"), run at stage "
                f"{experiments.stage_number(job['stage'])} on map {job['map_id']} of "
                f"`{job['map_set']}`" + (" (an unseen map; not in the preset)" if job["extra"]
                                         else ""))
        if not ckpt.is_file():
            lines += [f"* {what}: *skipped, the checkpoint file is missing.*", ""]
            continue
        task = TaskSpec.on_maps(job["stage"], [job["map_id"]], map_set=job["map_set"],
                                episode_steps=job["episode_steps"], image_size=job["image_size"])
        steps = min(STRIP_STEPS, job["episode_steps"])
        every = STRIP_EVERY if steps >= 2 * STRIP_EVERY else max(1, steps // 8)
        strip = attention.attention_strip(ckpt, task, steps=steps, every=every, seed=0,
                                          scale=STRIP_SCALE)
        name = f"attention_{_slug(job['label'])}.png"
        figure_strip(strip, job, every, res.root / REPORT_DIR / name)
        figures.append(name)
        lines += [f"* {what}:", "", f"  ![attention {job['label']}]({name})", ""]
    return lines


def _train_note(res: Results, trial_id: str) -> str:
    spec = (res.status.get(trial_id) or {}).get("spec") or {}
    train = spec.get("train") or {}
    if not train:
        return ""
    stage = experiments.stage_number(train["stage"])
    return f"; trained {train['steps']:,} steps at stage {stage} on {len(train['map_ids'])} map(s)"


def _learner_curves(res: Results) -> list[tuple]:
    """``(trial, Curve)`` for each training trial whose ``progress.csv`` exists, in grid order."""
    from mjnav import curves

    found = []
    for t in res.trials:
        path = experiments.trial_dir(res.root, t.id) / "train" / "progress.csv"
        if t.train is not None and path.is_file():
            found.append((t, curves.read_curve(path)))
    return found


def _section_training(res: Results, out: Path, figures: list[str]) -> list[str]:
    lines = ["## Training curves", ""]
    if res.preset.agent != LEARNER:
        return lines + [f"*Skipped: the agent `{res.preset.agent}` is not trained.*", ""]
    found = _learner_curves(res)
    if not found:
        return lines + ["*Skipped: no training run has logged progress yet.*", ""]
    table = []
    for t, c in found:
        done = res.status.get(t.id, {}).get("status") == "done"
        table.append([experiments.stage_number(t.train.stage), model_label(t.train), t.seed,
                      f"{c.last_step:,} of {t.train.steps:,}" + ("" if done else " (running)"),
                      f"{c.wall_time / 60:.1f}", fmt(c.steps_per_s, 0), len(c.steps),
                      fmt(c.final("reward")), fmt(c.final("goals"))])
    lines += ["The learner's training runs (`trials/ID/train/progress.csv`): episode reward and "
              "goals while training (apples and textures as in the preset's `[train]`, sampled "
              "actions), so they differ from the evaluation tables above. *Final* is the mean "
              "over the last 20% of the logged intervals.", "",
              md_table(("Stage", "Model", "Seed", "Agent steps", "Minutes", "Steps/s",
                        "Intervals with episodes", "Final reward", "Final goals"), table), ""]
    if not any(len(c.steps) for _, c in found):
        return lines + ["*No training episode has ended yet: no curve to draw.*", ""]
    figure_training(found, out / FIG_TRAINING)
    figures.append(FIG_TRAINING)
    lines += [f"![Training curves]({FIG_TRAINING})", "",
              f"*{FIG_TRAINING}: episode reward while training against agent steps, one panel "
              f"per stage and one line per model (moving average; the raw intervals faint).*", ""]
    return lines


def write_report(results_dir, attention: bool = True) -> Path:
    """Writes ``results_dir/report/report.md`` and its figures; returns the report's path.

    ``attention``: draw the attention strips (each plays one episode with its checkpoint).
    Raises :class:`NotAResultsDir` (a ValueError) for a directory that is not a suite's results.
    """
    res = load_results(results_dir)
    out = res.root / REPORT_DIR
    out.mkdir(parents=True, exist_ok=True)
    figures: list[str] = []
    lines = _header(res)
    lines += _section_stages(res, out, figures)
    lines += _section_unseen(res, out, figures)
    lines += _section_planning(res)
    lines += _section_attention(res, out, figures, attention)
    lines += _section_training(res, out, figures)
    lines += ["---", f"Written by `mjnav report` from `{TRIALS_DIR}/*/result.json` "
              f"({len(res.rows)} rows) and `{ATTENTION_FILE}`; figures: "
              + (", ".join(f"`{f}`" for f in figures) or "none") + "."]
    path = out / REPORT_FILE
    text = "\n".join(lines) + "\n"
    atomic_write_text(path, text)
    for old in out.glob("*.png"):  # Figures of an earlier report that this one no longer has.
        if old.name not in figures:
            old.unlink()
    return path
