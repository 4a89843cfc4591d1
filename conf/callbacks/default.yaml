model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: best
  monitor: val/loss
  mode: min
  save_top_k: 1
  # last.ckpt at every epoch end: what resume continues from
  save_last: true
  auto_insert_metric_name: false
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: val/loss
  # docs/method.md: 10 epochs without a strictly lower validation loss
  patience: 10
  min_delta: 0.0
  mode: min
  check_finite: true
