# Microseconds in run dirs: jobs launched in the same second never share a directory.
run:
  dir: outputs/${task_name}/${now:%Y-%m-%d_%H-%M-%S_%f}
sweep:
  dir: multirun/${task_name}/${now:%Y-%m-%d_%H-%M-%S_%f}
  subdir: ${hydra.job.num}
job:
  chdir: false
