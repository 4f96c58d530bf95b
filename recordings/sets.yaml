# Which simulated runs are for choosing the estimator's parameters and which for reporting.
#
# Every entry is simulated for each of the five experiments:
#   python -m graspstate.services.sim.make_recordings --set tuning --out DIR
# writes DIR/<scenario>_v<variant>_s<seed>.mcap (variant: the true motion, seed: sensor noise,
# biases and realism draws; see graspstate sim --help) and DIR/set.json (which runs are valid
# experiments: object held, the experiment's motion present).
#
# tuning:    parameters (EkfConfig defaults, thresholds) may be chosen on these runs, and on the
#            shipped recordings (variant 0), which earlier work tuned on.
# reporting: never used for choosing anything; docs/results.md reports its figures on every run
#            of it that is a valid experiment, with the count of invalid ones beside them.
# Held-out runs beyond both sets are used by reviewers to check the reported figures.
tuning:
  realism: paper
  runs:
    - {variant: 1, seed: 101}
    - {variant: 2, seed: 102}
    - {variant: 3, seed: 103}
    - {variant: 4, seed: 104}
reporting:
  realism: paper
  runs:
    - {variant: 21, seed: 221}
    - {variant: 22, seed: 222}
    - {variant: 23, seed: 223}
    - {variant: 24, seed: 224}
    - {variant: 25, seed: 225}
    - {variant: 26, seed: 226}
