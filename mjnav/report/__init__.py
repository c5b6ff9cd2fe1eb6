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

One module a job: :mod:`~mjnav.report.results` reads the directory, :mod:`~.tables` aggregates
and formats, :mod:`~.figures` draws, :mod:`~.document` writes ``report.md``.
"""

from mjnav.report.document import REPORT_DIR, REPORT_FILE, write_report
from mjnav.report.figures import FIG_STAGES, FIG_TRAINING, FIG_UNSEEN
from mjnav.report.results import NotAResultsDir, Results, load_results
from mjnav.report.tables import PAPER_AGENT, fmt, map_mean, map_median, md_table, pooled

__all__ = ["FIG_STAGES", "FIG_TRAINING", "FIG_UNSEEN", "NotAResultsDir", "PAPER_AGENT",
           "REPORT_DIR", "REPORT_FILE", "Results", "fmt", "load_results", "map_mean",
           "map_median", "md_table", "pooled", "write_report"]
