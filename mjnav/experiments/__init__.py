"""The paper's whole study as one grid of trials: presets, grid expansion, execution, results.

    from mjnav import backends, experiments
    report = experiments.run_suite("smoke", "results/smoke", backends.LocalBackend())  # or a TOML path
    print(experiments.format_report(report.rows))

or ``mjnav suite --preset smoke --out results/smoke [--backend ray]``.

1. **Preset** (:func:`load_preset`): a TOML file naming the agent (the learner ``"nav_a3c"`` or a
   baseline), the baselines, the seeds, the budgets and the four studies of Dhiman et al. 2018:

   * ``[stages]`` study 1: the five stages.  Stages 1-4 train one model per map and stage and
     evaluate it there; stage 5 trains one model on the first ``random_map_train_maps`` maps
     and evaluates it on each of ``maps`` (the paper's ten).
   * ``[unseen]`` study 2: one random-map model per ``train_map_counts`` K (the first K maps of
     ``train_map_set``), each evaluated on ``test_maps`` of ``test_map_set`` with random
     textures on/off x apples at each of ``apple_probs``.
   * ``[planning]`` study 3: the random-map model trained on ``train_maps`` maps, evaluated on
     the Square, Goal and Wrench maps with the goal put on the left or the right branch.
   * ``[attention]`` study 4: which trained model draws attention strips on which map; the strips
     themselves are :mod:`mjnav.attention`'s job, this module records the checkpoints in
     ``attention.json``.

   The shipped presets live in ``assets/presets`` (``smoke``: minutes on 2 cores; ``paper``: the
   paper's budgets); copy one and edit it.

2. **Grid** (:func:`expand`): a list of :class:`Trial`.  A trial is an optional
   :class:`TrainSpec` (one A3C run) and the :class:`EvalSpec` s run with its model.  Trials with
   equal TrainSpecs are merged, so the model trained on 1000 maps serves study 1's stage 5,
   study 2's K=1000 and study 3 at once.  Every baseline (and a baseline ``agent``) gets one
   eval-only trial per distinct evaluation of the grid.  Trial ids are a readable slug plus a
   short hash of the trial's spec (``nav_a3c-stage1-map127-seed0-1a2b3c4d``).

3. **Execution** (:func:`run_trial`): train with :func:`mjnav.train.train` into
   ``ROOT/trials/ID/train`` (resumed from its checkpoint after an interruption), then
   :func:`mjnav.evaluate.evaluate` each EvalSpec into ``ROOT/trials/ID/eval/LABEL`` (resumable
   too), with a :class:`~mjnav.agents.nav_a3c_agent.NavA3CAgent` on the checkpoint or the
   baseline's registry name.  A trial's output (training and evaluation progress) goes to
   ``ROOT/trials/ID/log.txt``.

4. **Results** (:func:`run_suite`), in ``ROOT``:

   * ``preset.toml``: the preset's text.  A rerun with the same preset resumes: finished trials
     are skipped, failed and unfinished ones run again.  Another preset is refused.
   * ``trials/ID/result.json`` (atomic): status ``done`` or ``failed``, the error with its
     traceback, attempts so far, elapsed seconds, the rows, the checkpoint (relative to ROOT).
     A failed trial is run again up to ``max_retries`` times per invocation.
   * ``summary.csv``: every finished trial's rows (:data:`ROW_COLUMNS`: the study tags, then
     :data:`mjnav.evaluate.SUMMARY_COLUMNS`), rewritten after each trial.
   * ``attention.json``: study 4's strips with the checkpoint each one uses.
   * ``suite.log``: a line per trial start and finish, as printed.

   Where the trials run is a backend's business (:mod:`mjnav.backends`): spawn processes on this
   machine, or Ray tasks on a cluster; only this process writes the files above.

One module a job: :mod:`~mjnav.experiments.preset` (the TOML schema), :mod:`~.grid` (the
expansion into trials), :mod:`~.trial` (running one), :mod:`~.results` (the directory's files)
and :mod:`~.driver` (the loop over a backend); the names below are the package's interface.
"""

from mjnav.experiments.driver import SuiteReport, claim_root, format_report, run_suite
from mjnav.experiments.grid import (AttentionSpec, EvalSpec, Trial, TrainSpec, check_trials, expand,
                                    stage_number)
from mjnav.experiments.preset import (EXECUTION_KEYS, LEARNER, OWN_A3C_FIELDS, PLANNING_STAGE,
                                      RANDOM_MAP_STAGE, SIDES, STAGES, STUDIES, Preset,
                                      load_preset, parse_preset, shipped_presets)
from mjnav.experiments.results import (ATTENTION_FILE, LOG_FILE, PRESET_FILE, RESULT_FILE,
                                       ROW_COLUMNS, ROW_TAGS, SUMMARY_FILE, TRIAL_LOG, TRIALS_DIR,
                                       read_result, trial_dir, write_summary)
from mjnav.experiments.trial import result_rows, run_trial, train_model

__all__ = [
    "ATTENTION_FILE", "AttentionSpec", "EXECUTION_KEYS", "EvalSpec", "LEARNER", "LOG_FILE",
    "OWN_A3C_FIELDS", "PLANNING_STAGE", "PRESET_FILE", "Preset", "RANDOM_MAP_STAGE",
    "RESULT_FILE", "ROW_COLUMNS", "ROW_TAGS", "SIDES", "STAGES", "STUDIES", "SUMMARY_FILE",
    "SuiteReport", "TRIALS_DIR", "TRIAL_LOG", "TrainSpec", "Trial", "check_trials", "claim_root",
    "expand", "format_report", "load_preset", "parse_preset", "read_result", "result_rows",
    "run_suite", "run_trial", "shipped_presets", "stage_number", "train_model", "trial_dir",
    "write_summary",
]
