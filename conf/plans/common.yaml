# @package _global_
# What both plans of `cnfctl study` share (conf/study.yaml: the paper's experiment and the recipe;
# conf/levers.yaml: the levers that led to the recipe): where runs are tracked and exported, the
# seeds, Table I's settings, the reference controllers and the targets (docs/experiments.md).
experiment: study     # MLflow experiment; run folders in <train.out>/study/<run_id>/
results: results      # committed tree: runs/<name>/seed<k>/, offsets/, the plans' records and pages
seeds: 0..9           # seeds of every entry without its own `seeds` ("a..b" inclusive, or a list); `seeds=` on the command line trains a subset in one sitting, the plan stays this
only: null            # null = every entry of the plan; or a list of names to train in this sitting
extra: []             # overrides applied to every training run (e.g. exploration settings)
# Overrides of `cnfctl eval-offsets` (conf/eval_offsets.yaml), e.g. [trials=5]. reuse=true: a
# sitting that adds runs evaluates only them; the cells of runs already in the committed tables
# are read back from their episodes.csv (same settings only; docs/experiments.md, "Table I").
# Table I covers the best run of every entry under results/runs/, of both plans.
offsets: [reuse=true]
# Reference controllers (conf/references.yaml), rows of Table I next to the learned policies:
# same cells, trials and start rule; hand-written, not learned.
references: [scripted, linear_best]
# What the generated pages check (docs/experiments.md, "The study"), each met / missed / open from
# the files: named profiles, each applied to the entries it lists (of the plan being reported).
targets:
  threshold: 0.9      # success level: final deterministic evaluation success >= it
  profiles:
    # CNF-TI under parameter-space search: every seed, fast, Table I and the held-out starts.
    cnf_ti:
      entries: [cnf_ti_fixed_kz150_ars, cnf_ti_ars, cnf_ti_yxz_ars, cnf_ti_gains_ars,
                cnf_ti_gz100_ars, cnf_ti_gz100s_ars, cnf_ti_gz100s_sched_ars, cnf_ti_gz100w_ars,
                cnf_ti_fixed_gains_ars]
      seeds_above: {at_least: 10, of: 10}   # final eval success >= threshold on N of M seeds
      steps_to_threshold: {at_most: 300000} # median env steps to the first evaluation >= it
      offsets: {at_least: 55}               # Table I of the best run: successes of the 60 trials
      offsets_pooled: {at_least: 0.85}      # Table I pooled over every run: success rate
      heldout_mean: {at_least: 0.90}        # mean held-out success over the finished runs
    # CNF-N with the recipe: every seed, the held-out starts, Table I.
    cnf_n_recipe:
      entries: [cnf_n_yxz_fixed_kz150_ars]
      seeds_above: {at_least: 10, of: 10}
      heldout_mean: {at_least: 0.95}
      offsets: {at_least: 50}
    # CNF-N under parameter-space search from the paper's start.
    cnf_n:
      entries: [cnf_n_yxz_ars, cnf_n_ars]
      seeds_above: {at_least: 7, of: 10}
      offsets: {at_least: 35}
    # PPO from the recipe's start: the paper's claim for its learner, median steps to 0.9 <= 5e5.
    ppo_recipe:
      entries: [cnf_ti_fixed_kz150_gains_ppo]
      seeds_above: {at_least: 8, of: 10}
      steps_to_threshold: {at_most: 500000}
    # The paper's claim for its learner (PPO, the paper's setting).
    paper:
      entries: [cnf_ti, cnf_n]
      seeds_above: {at_least: 8, of: 10}
