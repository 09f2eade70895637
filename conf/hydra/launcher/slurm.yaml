# SLURM through the submitit launcher (pip install -e ".[slurm]"), one node of 8 GPUs, one
# task per GPU (Lightning picks up the SLURM environment for DDP):
#   python train.py -m hydra/launcher=slurm experiment=megadepth_ihls \
#       hydra.launcher.partition=gpu hydra.launcher.account=myproject data.root=... data.index=...
# Replace the placeholders below (or override them on the command line). With nodes > 1
# set trainer.num_nodes to the same value.
defaults:
  - submitit_slurm

partition: null          # your GPU partition
account: null            # your accounting project, if the cluster needs one
qos: null
constraint: null         # e.g. volta32gb
nodes: 1
gpus_per_node: 8
tasks_per_node: 8
cpus_per_task: 10
mem_gb: 320
timeout_min: 4320
signal_delay_s: 120
# requeue on timeout or preemption; training resumes from ckpt_path=last
max_num_timeout: 3
array_parallelism: 64
name: ${hydra.job.name}
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
setup: []
