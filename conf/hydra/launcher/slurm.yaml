# SLURM through submitit (pip install -e .[sweep]): each job of a multirun is one SLURM job
# (one sbatch array for the sweep) of trainer.num_nodes nodes with one task per device
# (trainer.devices per node). Lightning reads the ranks from SLURM, so DDP needs nothing
# more. The cache and log folders must be on a file system every node sees; the caches are
# prepared on the submitting machine before the jobs start (cdr.experiment.callbacks.PrepareBeforeFanOut).
#   python train.py -m hydra/launcher=slurm hydra.launcher.partition=gpu trainer=ddp \
#     trainer.devices=4 trainer.num_nodes=2 seed=0,1,2,3,4
# More sbatch options: hydra.launcher.account=..., hydra.launcher.qos=...,
# +hydra.launcher.additional_parameters.mail-type=END; the jobs' environment:
# 'hydra.launcher.setup=[module load cuda,source .venv/bin/activate]'
defaults:
  - submitit_slurm
  - _self_

# minutes per job (training, then testing its best checkpoint)
timeout_min: 720
nodes: ${oc.select:trainer.num_nodes,1}
tasks_per_node: ${trainer.devices}
# one GPU per task; for CPU-only jobs: hydra.launcher.gpus_per_node=null
gpus_per_node: ${trainer.devices}
# per task: data loading workers and torch threads
cpus_per_task: 8
mem_gb: 64
