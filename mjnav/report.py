"""The paper's figures and tables from a suite's results directory, ours beside the paper's.

    from mjnav import report
    path = report.write_report("results/smoke")     # results/smoke/report/report.md

or ``mjnav report results/smoke``.  It reads what :func:`mjnav.experiments.run_suite` wrote
(``preset.toml``, ``trials/ID/result.json``, ``attention.json``; the rows come from the trials'
own results, so a lost ``summary.csv`` loses nothing) and writes,
in ``ROOT/report/`` (every file atomically):

* ``report.md``: the run (preset, agent, budgets, episodes, trials done or failed), then one
  section per study of Dhiman et al. 2018 with its tables; the paper's NavA3C+D1D2L numbers
  (:func:`mjnav.paper.results`) are a row beside ours in every table that has a counterpart;
* ``fig4_stages.png`` (study 1, the paper's Figure 4): reward, latency 1:>1 and distance
  inefficiency per map (bars, one per agent) for each stage, the paper's stage value dashed;
* ``fig5_unseen_maps.png`` (study 2, Figure 5): the same metrics against the number of training
  maps K, one line per evaluation variant (random textures on/off x apples), the baselines as
  horizontal lines, the paper's curve dashed;
* ``attention_LABEL.png`` (study 4, Figure 6): the attention strips of :mod:`mjnav.attention`
  for each strip of ``attention.json`` whose checkpoint exists, plus the same model on an unseen
  map (the first test map of study 2, or map 1 of ``09x09-testing``);
* ``training_curves.png``: each trained model's episode reward against agent steps (from its
  ``trials/ID/train/progress.csv``, :mod:`mjnav.curves`), one panel per stage, beside a table
  of steps, minutes, steps/s and the final training reward.

PNG files of an earlier report in ``ROOT/report/`` that this one does not write are removed.

Study 3 (planning maps) is a table: the shortest-path rate per map, side and agent.  A study
that the preset leaves out, or that has no finished rows yet, is skipped with a note.

Aggregates.  A row of ``summary.csv`` is one map; a table's value over several maps (and seeds)
is the mean over all their episodes where the metric is defined (weights: ``episodes``,
``latency_n``, ``di_n``, ``shortest_path_rate_n``), and "±" the std of those episodes (the
pooled sample std).  ``latency_rom`` (the paper's ratio of means) has no per-episode values: it
is the mean over maps.  The paper's stage table gives the median of the Manhattan DI; ours is the
median over maps of each map's mean.  The figures plot the paper's definitions: latency as the
ratio of means, DI with Manhattan distances.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from mjnav.files import atomic_write, atomic_write_text
from mjnav import aggregates, experiments, paper
from mjnav.experiments import (ATTENTION_FILE, LEARNER, PRESET_FILE, RANDOM_MAP_STAGE, STAGES,
                               SUMMARY_FILE, TRIALS_DIR, Preset)

REPORT_DIR, REPORT_FILE = "report", "report.md"
FIG_STAGES, FIG_UNSEEN = "fig4_stages.png", "fig5_unseen_maps.png"
FIG_TRAINING = "training_curves.png"
STRIP_STEPS, STRIP_EVERY = 160, 20   # Attention strips: 8 frames, every 20 steps.
STRIP_SCALE = 4                      # Nearest-neighbour upscaling of the strips' frames.
PAPER_AGENT = "paper: NavA3C+D1D2L"
PAPER_VARIANT = (True, 0.0)          # The paper's tables: random textures on, apples off.

# The count each metric's mean is over (see the module docstring).
N_COLUMN = {"reward": "episodes", "goals": "episodes", "spl": "episodes", "latency": "latency_n",
            "di": "di_n", "di_manhattan": "di_n", "shortest_path_rate": "shortest_path_rate_n"}
_METRIC_LABELS = {"reward": "reward", "latency_rom": "latency 1:>1",
                  "di_manhattan": "DI (Manhattan)"}


class NotAResultsDir(ValueError):
    """The directory given is not a suite's results directory (no readable preset.toml)."""


# ----------------------------------------------------------------------------------------------
# Reading a results directory
# ----------------------------------------------------------------------------------------------

@dataclass
class Results:
    """What :func:`load_results` reads from a results directory."""

    root: Path
    preset: Preset
    rows: list[dict]            # The finished trials' rows (summary.csv's, from result.json).
    trials: list                # experiments.Trial of the preset's grid.
    status: dict[str, dict]     # trial id -> its result.json (absent: never finished).
    strips: list[dict]          # attention.json's strips (checkpoint relative to root).

    def study_rows(self, study: str) -> list[dict]:
        return [r for r in self.rows if r["study"] == study]

    def trials_of(self, study: str) -> list:
        return [t for t in self.trials if study in t.studies]


def load_results(results_dir) -> Results:
    """Reads a results directory; :class:`NotAResultsDir` (a ValueError) when it is not one."""
    import json

    root = Path(results_dir)
    if not root.is_dir():
        raise NotAResultsDir(f"{root} is not a directory; give a results directory written by "
                             f"'mjnav suite --out DIR'")
    preset_path = root / PRESET_FILE
    if not preset_path.is_file():
        raise NotAResultsDir(f"{root} is not a results directory: it has no {PRESET_FILE} "
                             f"(write one with 'mjnav suite --preset NAME --out {root}')")
    try:
        preset = experiments.parse_preset(preset_path.read_text(), name=str(preset_path))
    except ValueError as exc:
        raise NotAResultsDir(f"{root} holds an unreadable {PRESET_FILE}: {exc}") from None
    trials = experiments.expand(preset)
    status = {t.id: r for t in trials if (r := experiments.read_result(root, t.id)) is not None}
    # The trials' own result.json files are the record; summary.csv is derived from them (by
    # the suite), so a lost or garbled summary.csv loses nothing here.
    rows = [row for t in trials if status.get(t.id, {}).get("status") == "done"
            for row in status[t.id].get("rows", [])]
    strips = []
    if (root / ATTENTION_FILE).is_file():
        try:
            strips = json.loads((root / ATTENTION_FILE).read_text()).get("strips", [])
        except ValueError as exc:
            raise ValueError(f"{root / ATTENTION_FILE} is not readable: {exc}") from None
    return Results(root, preset, rows, trials, status, strips)


# ----------------------------------------------------------------------------------------------
# Aggregates and formatting
# ----------------------------------------------------------------------------------------------

def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def pooled(rows: Sequence[dict], metric: str) -> tuple[float, float, int]:
    """``(mean, std, n)`` of ``metric`` over all the episodes of ``rows`` where it is defined:
    the per-map means weighted by their counts, the pooled sample std (nan below 2)."""
    parts = []
    for r in rows:
        n = r.get(N_COLUMN[metric]) or 0
        if n > 0 and _finite(r.get(metric)):
            s = r.get(f"{metric}_std")
            parts.append((n, r[metric], s if _finite(s) else 0.0))
    total = sum(n for n, _, _ in parts)
    if not total:
        return math.nan, math.nan, 0
    mean = sum(n * m for n, m, _ in parts) / total
    if total < 2:
        return mean, math.nan, total
    ss = sum((n - 1) * s * s + n * (m - mean) ** 2 for n, m, s in parts)
    return mean, math.sqrt(max(ss, 0.0) / (total - 1)), total


def map_mean(rows: Sequence[dict], metric: str) -> float:
    """The mean over rows (maps) of a metric's finite values (nan if none)."""
    values = [r[metric] for r in rows if _finite(r.get(metric))]
    return sum(values) / len(values) if values else math.nan


def map_median(rows: Sequence[dict], metric: str) -> float:
    values = [r[metric] for r in rows if _finite(r.get(metric))]
    return statistics.median(values) if values else math.nan


def fmt(value, digits: int = 2) -> str:
    """A number for a table: ``digits`` decimals, "–" for None or nan."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}f}"


def fmt_pm(mean: float, std: float) -> str:
    if not _finite(mean):
        return "–"
    return fmt(mean) + (f" ± {fmt(std)}" if _finite(std) else "")


def md_table(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    """A GitHub-flavoured markdown table (cells are str()-ed; "|" escaped)."""
    cell = lambda v: str(v).replace("|", "\\|")  # noqa: E731
    lines = ["| " + " | ".join(cell(h) for h in header) + " |",
             "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def _agents(rows: Sequence[dict]) -> list[str]:
    """Agents in a stable order: the learner first, then as they appear."""
    names = list(dict.fromkeys(r["agent"] for r in rows))
    return sorted(names, key=lambda a: (a != LEARNER, names.index(a)))


def _group_by(rows: Sequence[dict], key: Callable) -> dict:
    groups: dict = {}
    for r in rows:
        groups.setdefault(key(r), []).append(r)
    return groups


def _steps(rows: Sequence[dict]) -> str:
    steps = sorted({r["train_steps"] for r in rows if r.get("train_steps") is not None})
    return ", ".join(f"{s:,}" for s in steps) if steps else "– (not trained)"


def _episodes(rows: Sequence[dict]) -> str:
    eps = sorted({r["episodes"] for r in rows if r.get("episodes") is not None})
    return "/".join(str(e) for e in eps) if eps else "–"


# ----------------------------------------------------------------------------------------------
# Files
# ----------------------------------------------------------------------------------------------

def _save_figure(fig, path: Path) -> None:
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110, bbox_inches="tight"))


def _new_figure(width: float, height: float):
    from matplotlib.figure import Figure  # No pyplot: no global backend or figure state.

    return Figure(figsize=(width, height))


def _colours(agents: Sequence[str]) -> dict[str, str]:
    return {a: f"C{i % 10}" for i, a in enumerate(agents)}


# ----------------------------------------------------------------------------------------------
# The sections
# ----------------------------------------------------------------------------------------------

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
    agents = _agents(rows)
    return (f"{what} Agents: {', '.join(f'`{a}`' for a in agents)}; training budget (agent "
            f"steps, from `{PRESET_FILE}`): {_steps(rows)}; {_episodes(rows)} episode(s) of "
            f"{res.preset.episode_steps} steps per map.")


def _metric_cells(rs: Sequence[dict]) -> list[str]:
    """One agent's cells shared by the study 1 and 2 tables: train steps, maps, episodes per
    map, reward, goals, latency 1:>1, latency (per episode), DI."""
    return [_steps(rs), str(len({(r["map_id"], r["seed"]) for r in rs})), _episodes(rs),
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
    by_stage = _group_by(rows, lambda r: r["stage"])
    for stage in sorted(by_stage):
        name = STAGES[stage - 1]
        if name in ref:
            p = ref[name]
            table.append([stage, PAPER_AGENT, "–", 10, 100, fmt(p["reward"]), fmt(p["goals"]),
                          fmt(p["latency"]), "–", "–", fmt(p["di_median"]), "–"])
        for agent in _agents(by_stage[stage]):
            rs = [r for r in by_stage[stage] if r["agent"] == agent]
            table.append([stage] + _stage_row(agent, rs))
    lines += ["Per stage (all maps):", "", md_table(header, table), ""]
    lines += _aggregate_lines(res, by_stage, ref)

    per_map = []
    for stage in sorted(by_stage):
        order = _agents(rows)
        for r in sorted(by_stage[stage],
                        key=lambda r: (r["map_id"], order.index(r["agent"]), r["seed"])):
            per_map.append([stage, r["map_id"], r["agent"], r["seed"], _steps([r]),
                            r["episodes"], fmt_pm(r["reward"], r["reward_std"]),
                            fmt_pm(r["goals"], r["goals_std"]), fmt(r["latency_rom"]),
                            fmt_pm(r["di"], r["di_std"]),
                            fmt_pm(r["di_manhattan"], r["di_manhattan_std"]),
                            fmt_pm(r["spl"], r["spl_std"])])
    lines += ["Per map (the bars of Figure 4):", "",
              md_table(("Stage", "Map", "Agent", "Seed", "Train steps", "Episodes", "Reward",
                        "Goals", "Latency 1:>1", "DI", "DI (Manhattan)", "SPL"), per_map), ""]
    _figure_stages(rows, by_stage, ref, out / FIG_STAGES)
    figures.append(FIG_STAGES)
    lines += [f"![Figure 4: per map and stage]({FIG_STAGES})", "",
              f"*{FIG_STAGES}: per stage (columns) and map (x), the mean reward, latency 1:>1 "
              f"(ratio of means) and DI (Manhattan) of each agent, ± the std over episodes; "
              f"dashed: the paper's value for the stage (DI: its median).*", ""]
    return lines


def _aggregate_lines(res: Results, by_stage: dict, ref: dict) -> list[str]:
    """Study 1's reward aggregated over maps: IQM, mean and median with rliable's intervals."""
    table = []
    for stage in sorted(by_stage):
        agents = _agents(by_stage[stage])
        scores = {a: aggregates.episode_scores(res.root, [r for r in by_stage[stage]
                                                          if r["agent"] == a]) for a in agents}
        estimates = aggregates.interval_estimates(scores, seed=stage)
        paper_mean = ref.get(STAGES[stage - 1], {}).get("reward", math.nan)
        for agent in agents:
            e = estimates[agent]
            table.append([stage, agent, scores[agent].shape[1], scores[agent].shape[0]]
                         + [f"{fmt(p)} [{fmt(lo)}, {fmt(hi)}]" for p, lo, hi in
                            (e[name] for name in aggregates.AGGREGATES)] + [fmt(paper_mean)])
    return ["Reward aggregated over maps, with 95% stratified-bootstrap intervals (episodes "
            "resampled within each map; rliable, Agarwal et al. 2021).  The IQM is the mean of "
            "the middle half of all episodes' rewards; mean and median are of the per-map means, "
            "as the paper reports them:", "",
            md_table(("Stage", "Agent", "Maps", "Episodes per map", "IQM", "Mean of maps",
                      "Median of maps", "Paper: mean of maps"), table), ""]


def _figure_stages(rows, by_stage: dict, ref: dict, path: Path) -> None:
    agents = _agents(rows)
    colours = _colours(agents)
    stages = sorted(by_stage)
    metrics = (("reward", True, "reward"), ("latency_rom", None, "latency"),
               ("di_manhattan", True, "di_median"))  # (metric, has a std, the paper's key)
    fig = _new_figure(2.2 + 3.0 * len(stages), 7.5)
    axes = fig.subplots(len(metrics), len(stages), squeeze=False)
    width = 0.8 / max(1, len(agents))
    for j, stage in enumerate(stages):
        srows = by_stage[stage]
        map_ids = sorted({r["map_id"] for r in srows})
        for i, (metric, std, paper_key) in enumerate(metrics):
            ax = axes[i][j]
            for k, agent in enumerate(agents):
                per_map = _group_by([r for r in srows if r["agent"] == agent],
                                    lambda r: r["map_id"])  # Seeds pooled.
                xs = [x for x, m in enumerate(map_ids) if m in per_map]
                if not xs:
                    continue
                if std is None:
                    ys, err = [map_mean(per_map[map_ids[x]], metric) for x in xs], None
                else:
                    stats = [pooled(per_map[map_ids[x]], metric) for x in xs]
                    ys = [s[0] for s in stats]
                    err = [s[1] if _finite(s[1]) else 0.0 for s in stats]
                centres = [x - 0.4 + width * (k + 0.5) for x in xs]
                ax.bar(centres, ys, width, yerr=err, color=colours[agent], label=agent,
                       capsize=2)
                for c, y in zip(centres, ys):
                    if not _finite(y):  # Undefined (e.g. no second goal hit): say so.
                        ax.text(c, 0, "n/a", ha="center", va="bottom", fontsize=7,
                                rotation=90, color=colours[agent])
            value = ref.get(STAGES[stage - 1], {}).get(paper_key)
            if value is not None:
                ax.axhline(value, color="k", linestyle="--", linewidth=1, label=PAPER_AGENT)
            ax.set_xticks(range(len(map_ids)), [str(m) for m in map_ids], fontsize=8)
            ax.set_xlim(-0.5, len(map_ids) - 0.5)
            if i == 0:
                ax.set_title(f"stage {stage}", fontsize=10)
            if i == len(metrics) - 1:
                ax.set_xlabel("map", fontsize=9)
            if j == 0:
                ax.set_ylabel(_METRIC_LABELS[metric], fontsize=9)
            ax.tick_params(labelsize=8)
    handles = {}
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    labels = list(handles)
    fig.legend([handles[lab] for lab in labels], labels, loc="upper center",
               ncol=min(len(labels), 2 + 2 * len(stages)), fontsize=8,
               bbox_to_anchor=(0.5, 0.965))
    fig.suptitle("Study 1 (Figure 4): stages x maps", y=0.995, fontsize=11)
    rows_of_legend = math.ceil(len(labels) / min(len(labels), 2 + 2 * len(stages)))
    fig.subplots_adjust(top=0.9 - 0.025 * rows_of_legend, hspace=0.3, wspace=0.25)
    _save_figure(fig, path)


def _variant(r: dict) -> tuple[bool, float]:
    return (bool(r["random_textures"]), float(r["apple_prob"] or 0.0))


def _variant_label(v: tuple[bool, float]) -> str:
    return f"textures {fmt(v[0])}, apples {v[1]:g}"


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
    groups = _group_by(rows, lambda r: (r["train_maps"] if r["agent"] == LEARNER else None,
                                        _variant(r)))
    keys = sorted(groups, key=lambda k: (k[0] is None, k[0] or 0, not k[1][0], k[1][1]))
    shown_paper = set()
    for k, variant in keys:
        if k is not None and str(k) in ref and k not in shown_paper:
            p = ref[str(k)]
            shown_paper.add(k)
            table.append([k, _variant_label(PAPER_VARIANT), PAPER_AGENT, "–", 100, 100,
                          fmt(p["reward"]), fmt(p["goals"]), fmt(p["latency"]), "–", "–",
                          fmt(p["di"])])
        for agent in _agents(groups[(k, variant)]):
            rs = [r for r in groups[(k, variant)] if r["agent"] == agent]
            table.append([fmt(k), _variant_label(variant), agent] + _metric_cells(rs)
                         + [fmt_pm(*pooled(rs, "di_manhattan")[:2])])
    missing = [k for k in ref if k.isdigit() and int(k) not in shown_paper]
    lines += [md_table(header, table), ""]
    if missing:
        lines += [f"The paper also reports K = {', '.join(missing)} (textures on, apples off): "
                  + "; ".join(f"K={k}: reward {fmt(ref[k]['reward'])}, latency "
                              f"{fmt(ref[k]['latency'])}, DI {fmt(ref[k]['di'])}" for k in missing)
                  + ".", ""]
    _figure_unseen(rows, ref, out / FIG_UNSEEN)
    figures.append(FIG_UNSEEN)
    lines += [f"![Figure 5: training maps K]({FIG_UNSEEN})", "",
              f"*{FIG_UNSEEN}: against K, the learner's mean over the held-out maps per "
              f"variant (± the std over episodes), the baselines' values in the "
              f"{_variant_label(PAPER_VARIANT)} variant (or the first there is) as dotted "
              f"lines, the paper's curve ({_variant_label(PAPER_VARIANT)}) dashed.*", ""]
    return lines


def _figure_unseen(rows, ref: dict, path: Path) -> None:
    agents = _agents(rows)
    colours = _colours(agents)
    learner = [r for r in rows if r["agent"] == LEARNER and r["train_maps"] is not None]
    variants = sorted({_variant(r) for r in rows}, key=lambda v: (not v[0], v[1]))
    base_variant = PAPER_VARIANT if PAPER_VARIANT in variants else variants[0]
    paper_k = sorted(int(k) for k in ref if k.isdigit())
    metrics = (("reward", "reward"), ("latency_rom", "latency"), ("di_manhattan", "di"))
    fig = _new_figure(13, 4.0)
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    markers = "osD^v<>"
    styles = ("-", "--", "-.", ":")
    for ax, (metric, paper_key) in zip(axes, metrics):
        for vi, variant in enumerate(variants):
            by_k = _group_by([r for r in learner if _variant(r) == variant],
                             lambda r: r["train_maps"])
            ks = sorted(by_k)
            if not ks:
                continue
            if metric == "latency_rom":
                ys, err = [map_mean(by_k[k], metric) for k in ks], None
            else:
                stats = [pooled(by_k[k], metric) for k in ks]
                ys = [s[0] for s in stats]
                err = [s[1] if _finite(s[1]) else 0.0 for s in stats]
            ax.errorbar(ks, ys, yerr=err, marker=markers[vi % len(markers)],
                        linestyle=styles[vi % len(styles)], color=colours.get(LEARNER, "C0"),
                        alpha=1.0 - 0.15 * vi, capsize=3,
                        label=f"{LEARNER}, {_variant_label(variant)}")
        for agent in agents:
            if agent == LEARNER:
                continue
            rs = [r for r in rows if r["agent"] == agent and _variant(r) == base_variant]
            value = map_mean(rs, metric) if metric == "latency_rom" else pooled(rs, metric)[0]
            if _finite(value):
                ax.axhline(value, color=colours[agent], linestyle=":", linewidth=1.5,
                           label=f"{agent} ({_variant_label(base_variant)})")
        ax.plot(paper_k, [ref[str(k)][paper_key] for k in paper_k], color="k", linestyle="--",
                marker="x", label=f"{PAPER_AGENT}, {_variant_label(PAPER_VARIANT)}")
        ax.set_xscale("log")
        ax.set_xlabel("training maps K", fontsize=9)
        ax.set_title(_METRIC_LABELS[metric], fontsize=10)
        ax.tick_params(labelsize=8)
    handles = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=3, fontsize=8,
               bbox_to_anchor=(0.5, -0.02 - 0.05 * math.ceil(len(handles) / 3)))
    fig.suptitle("Study 2 (Figure 5): unseen maps against the number of training maps",
                 fontsize=11)
    fig.subplots_adjust(wspace=0.22)  # The legend below is kept by savefig's tight bbox.
    _save_figure(fig, path)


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
    by_map = _group_by(rows, lambda r: r["planning_map"])
    for name in [m.name for m in pl.maps if m.name in by_map]:
        p = ref.get(name.lower())
        if p is not None:
            table.append([name, "both", PAPER_AGENT, "–", 100, "–",
                          fmt_pm(p["shortest_path_rate"], p["std"] if p["std"] is not None
                                 else math.nan)])
        for agent in _agents(by_map[name]):
            ars = [r for r in by_map[name] if r["agent"] == agent]
            for side in [s for s in experiments.SIDES if any(r["planning_side"] == s for r in ars)]:
                rs = [r for r in ars if r["planning_side"] == side]
                mean, std, n = pooled(rs, "shortest_path_rate")
                table.append([name, side, agent, _steps(rs), _episodes(rs), n, fmt_pm(mean, std)])
            mean, std, n = pooled(ars, "shortest_path_rate")
            table.append([name, "both", agent, _steps(ars), _episodes(ars), n, fmt_pm(mean, std)])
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
        kwargs = {"map_set": job["map_set"], "episode_steps": job["episode_steps"],
                  "image_size": job["image_size"]}
        if job["stage"] == RANDOM_MAP_STAGE:
            kwargs["train_map_ids"] = [job["map_id"]]
        else:
            kwargs["map_id"] = job["map_id"]
        steps = min(STRIP_STEPS, job["episode_steps"])
        every = STRIP_EVERY if steps >= 2 * STRIP_EVERY else max(1, steps // 8)
        strip = attention.attention_strip(ckpt, job["stage"], kwargs, steps=steps, every=every,
                                          seed=0, scale=STRIP_SCALE)
        name = f"attention_{_slug(job['label'])}.png"
        _figure_strip(strip, job, every, res.root / REPORT_DIR / name)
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


def _figure_strip(strip, job: dict, every: int, path: Path) -> None:
    from mjnav.attention import strip_frames

    h, w = strip.shape[:2]
    fig = _new_figure(max(4.0, w / 110), h / 110 + 0.6)
    ax = fig.add_axes((0.06, 0.02, 0.93, 0.8))
    ax.imshow(strip, interpolation="nearest")
    tile = STRIP_SCALE * job["image_size"]
    n = (w + 2) // (tile + 2)
    steps = list(strip_frames(n * every, every))
    ax.set_xticks([i * (tile + 2) + tile / 2 for i in range(n)], [f"step {s}" for s in steps],
                  fontsize=7)
    ax.xaxis.tick_top()
    ax.set_yticks([tile / 2, tile + 2 + tile / 2], ["frame", "attention"], fontsize=7)
    ax.set_title(f"{job['label']}: stage {experiments.stage_number(job['stage'])}, map "
                 f"{job['map_id']} of {job['map_set']}", fontsize=9, pad=14)
    _save_figure(fig, path)


def _learner_curves(res: Results) -> list[tuple]:
    """``(trial, Curve)`` for each training trial whose ``progress.csv`` exists, in grid order."""
    from mjnav import curves

    found = []
    for t in res.trials:
        path = experiments.trial_dir(res.root, t.id) / "train" / "progress.csv"
        if t.train is not None and path.is_file():
            found.append((t, curves.read_curve(path)))
    return found


def _model_label(train) -> str:
    """The model a TrainSpec trains, in the paper's words: its map, or how many maps."""
    if train.stage == RANDOM_MAP_STAGE:
        n = len(train.map_ids)
        return f"{n} map{'s' if n != 1 else ''}"
    return f"map {train.map_ids[0]}"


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
        table.append([experiments.stage_number(t.train.stage), _model_label(t.train), t.seed,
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
    _figure_training(found, out / FIG_TRAINING)
    figures.append(FIG_TRAINING)
    lines += [f"![Training curves]({FIG_TRAINING})", "",
              f"*{FIG_TRAINING}: episode reward while training against agent steps, one panel "
              f"per stage and one line per model (moving average; the raw intervals faint).*", ""]
    return lines


def _figure_training(found: Sequence[tuple], path: Path) -> None:
    from mjnav import curves

    by_stage = _group_by(found, lambda tc: experiments.stage_number(tc[0].train.stage))
    stages = sorted(by_stage)
    fig = _new_figure(0.6 + 3.6 * len(stages), 3.4)
    axes = fig.subplots(1, len(stages), squeeze=False)[0]
    for ax, stage in zip(axes, stages):
        several_seeds = len({t.seed for t, _ in by_stage[stage]}) > 1
        for i, (t, c) in enumerate(by_stage[stage]):
            if not len(c.steps):
                continue
            colour = f"C{i % 10}"
            ax.plot(c.steps, c.reward, color=colour, alpha=0.25, linewidth=0.8)
            xs, ys = curves.smoothed(c.steps, c.reward)
            ax.plot(xs, ys, color=colour, linewidth=1.8,
                    label=_model_label(t.train) + (f", seed {t.seed}" if several_seeds else ""))
        ax.set_title(f"stage {stage}", fontsize=10)
        ax.set_xlabel("agent steps", fontsize=9)
        ax.tick_params(labelsize=8)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("episode reward (training)", fontsize=9)
    fig.suptitle("NavA3C+D1D2L training curves", fontsize=11)
    fig.tight_layout()
    _save_figure(fig, path)


# ----------------------------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------------------------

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
