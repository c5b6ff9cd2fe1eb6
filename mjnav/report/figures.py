"""The report's figures: the paper's Figures 4 and 5, attention strips, training curves."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

from mjnav import experiments
from mjnav.experiments import LEARNER, STAGES
from mjnav.files import atomic_write
from mjnav.report.tables import (METRIC_LABELS, PAPER_AGENT, PAPER_VARIANT, agent_order, group_by,
                                 is_finite, map_mean, model_label, pooled, variant_label,
                                 variant_of)

FIG_STAGES, FIG_UNSEEN = "fig4_stages.png", "fig5_unseen_maps.png"


FIG_TRAINING = "training_curves.png"


STRIP_SCALE = 4                      # Nearest-neighbour upscaling of the strips' frames.


def _save_figure(fig, path: Path) -> None:
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110, bbox_inches="tight"))


def _new_figure(width: float, height: float):
    from matplotlib.figure import Figure  # No pyplot: no global backend or figure state.

    return Figure(figsize=(width, height))


def _colours(agents: Sequence[str]) -> dict[str, str]:
    return {a: f"C{i % 10}" for i, a in enumerate(agents)}


def figure_stages(rows, by_stage: dict, ref: dict, path: Path) -> None:
    """Figure 4: per stage and map, each agent's reward, latency 1:>1 and Manhattan DI."""
    agents = agent_order(rows)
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
                per_map = group_by([r for r in srows if r["agent"] == agent],
                                    lambda r: r["map_id"])  # Seeds pooled.
                xs = [x for x, m in enumerate(map_ids) if m in per_map]
                if not xs:
                    continue
                if std is None:
                    ys, err = [map_mean(per_map[map_ids[x]], metric) for x in xs], None
                else:
                    stats = [pooled(per_map[map_ids[x]], metric) for x in xs]
                    ys = [s[0] for s in stats]
                    err = [s[1] if is_finite(s[1]) else 0.0 for s in stats]
                centres = [x - 0.4 + width * (k + 0.5) for x in xs]
                ax.bar(centres, ys, width, yerr=err, color=colours[agent], label=agent,
                       capsize=2)
                for c, y in zip(centres, ys):
                    if not is_finite(y):  # Undefined (e.g. no second goal hit): say so.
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
                ax.set_ylabel(METRIC_LABELS[metric], fontsize=9)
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


def figure_unseen(rows, ref: dict, path: Path) -> None:
    """Figure 5: the metrics against the number of training maps K, per variant."""
    agents = agent_order(rows)
    colours = _colours(agents)
    learner = [r for r in rows if r["agent"] == LEARNER and r["train_maps"] is not None]
    variants = sorted({variant_of(r) for r in rows}, key=lambda v: (not v[0], v[1]))
    base_variant = PAPER_VARIANT if PAPER_VARIANT in variants else variants[0]
    paper_k = sorted(int(k) for k in ref if k.isdigit())
    metrics = (("reward", "reward"), ("latency_rom", "latency"), ("di_manhattan", "di"))
    fig = _new_figure(13, 4.0)
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    markers = "osD^v<>"
    styles = ("-", "--", "-.", ":")
    for ax, (metric, paper_key) in zip(axes, metrics):
        for vi, variant in enumerate(variants):
            by_k = group_by([r for r in learner if variant_of(r) == variant],
                             lambda r: r["train_maps"])
            ks = sorted(by_k)
            if not ks:
                continue
            if metric == "latency_rom":
                ys, err = [map_mean(by_k[k], metric) for k in ks], None
            else:
                stats = [pooled(by_k[k], metric) for k in ks]
                ys = [s[0] for s in stats]
                err = [s[1] if is_finite(s[1]) else 0.0 for s in stats]
            ax.errorbar(ks, ys, yerr=err, marker=markers[vi % len(markers)],
                        linestyle=styles[vi % len(styles)], color=colours.get(LEARNER, "C0"),
                        alpha=1.0 - 0.15 * vi, capsize=3,
                        label=f"{LEARNER}, {variant_label(variant)}")
        for agent in agents:
            if agent == LEARNER:
                continue
            rs = [r for r in rows if r["agent"] == agent and variant_of(r) == base_variant]
            value = map_mean(rs, metric) if metric == "latency_rom" else pooled(rs, metric)[0]
            if is_finite(value):
                ax.axhline(value, color=colours[agent], linestyle=":", linewidth=1.5,
                           label=f"{agent} ({variant_label(base_variant)})")
        ax.plot(paper_k, [ref[str(k)][paper_key] for k in paper_k], color="k", linestyle="--",
                marker="x", label=f"{PAPER_AGENT}, {variant_label(PAPER_VARIANT)}")
        ax.set_xscale("log")
        ax.set_xlabel("training maps K", fontsize=9)
        ax.set_title(METRIC_LABELS[metric], fontsize=10)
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


def figure_strip(strip, job: dict, every: int, path: Path) -> None:
    """One attention strip (:mod:`mjnav.attention`), upscaled, saved as a PNG."""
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


def figure_training(found: Sequence[tuple], path: Path) -> None:
    """Each trained model's episode reward against agent steps, one panel per stage."""
    from mjnav import curves

    by_stage = group_by(found, lambda tc: experiments.stage_number(tc[0].train.stage))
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
                    label=model_label(t.train) + (f", seed {t.seed}" if several_seeds else ""))
        ax.set_title(f"stage {stage}", fontsize=10)
        ax.set_xlabel("agent steps", fontsize=9)
        ax.tick_params(labelsize=8)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("episode reward (training)", fontsize=9)
    fig.suptitle("NavA3C+D1D2L training curves", fontsize=11)
    fig.tight_layout()
    _save_figure(fig, path)
