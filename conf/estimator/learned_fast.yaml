# the learned estimator's speed preset: python eval.py estimator=learned_fast ckpt=PATH
# Only what differs from learned.yaml is written here; the rest are the estimator's defaults.
# Chosen on the validation stream (record: conf/protocol/learned_schedule.json, "fast").
_target_: twoview.estimators.build
name: learned
ckpt: ${ckpt}
schedule: [pose]
polish_iterations: 5
