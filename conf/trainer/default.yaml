_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
# docs/method.md: at most 300 epochs, early stopping after 10 without a lower validation loss
max_epochs: 300
min_epochs: 1
accelerator: auto
devices: 1
precision: 32-true
# same config and seed give the same numbers on CPU
deterministic: true
log_every_n_steps: 10
check_val_every_n_epoch: 1
num_sanity_val_steps: 0
enable_progress_bar: true
# the DataModule shards batches itself (identical global batches under DDP)
use_distributed_sampler: false
