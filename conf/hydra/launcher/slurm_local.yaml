# The slurm launcher's job, run on this machine by submitit's local executor: the same
# submitit path (pickled job, submitit folder, timeout) without a cluster. It differs from
# slurm.yaml only in the cluster settings (partition, account, resources, requeueing), so a
# sweep that runs here is the one sent to SLURM:
#   python train.py -m hydra/launcher=slurm_local experiment=... trainer=cpu
defaults:
  - submitit_local

nodes: 1
gpus_per_node: 0
tasks_per_node: 1
cpus_per_task: 1
mem_gb: 4
timeout_min: 4320
name: ${hydra.job.name}
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
