# the learned estimator's speed preset: python eval.py estimator=learned_fast ckpt=PATH
# Only what differs from learned.yaml is written here; the rest are the estimator's defaults.
# The fastest setting within 1 AUC@5 point of the best (mean of the three checkpoints) in
# learned.yaml's validation sweep (conf/protocol/learned_schedule.json).
_target_: twoview.estimators.build
name: learned
ckpt: ${ckpt}
schedule: [pose, pose]
