# Run and sweep folders under paths.log_dir, named by task and time (a run started in the
# same second as another takes `<time>_1`, cdr.experiment.config.run_dir); `resume=<run folder>`
# goes on in that folder, whose .hydra/ keeps the config and overrides it was started with.
run:
  dir: ${cdr_run_dir:${oc.select:resume,null},${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d_%H-%M-%S}}
output_subdir: ${cdr_output_subdir:${oc.select:resume,null}}
sweep:
  dir: ${paths.log_dir}/${task_name}/multirun/${now:%Y-%m-%d_%H-%M-%S}
  subdir: ${hydra.job.num}
job:
  chdir: false
callbacks:
  # a multirun starts by preparing the data caches its jobs share, once (cdr.experiment.callbacks)
  prepare_before_fan_out:
    _target_: cdr.experiment.callbacks.PrepareBeforeFanOut
  # a multirun ends in the paper's figures and a table (cdr.experiment.sweep)
  sweep_figures:
    _target_: cdr.experiment.callbacks.SweepCallback
# `python train.py --help`: the paper's five ablation axes first. Three are config groups;
# the crop factor and β are numbers, which Hydra cannot use as option names (it parses
# `cfactor=0.3` as a float, and a group option must be a string), so they are plain values
# and sweep the same way: `-m cfactor=0.3,0.5`, `-m beta=0,0.9,0.99,0.999`.
help:
  app_name: cdr
  header: |-
    ${hydra.help.app_name}: train and test CDR (Davydov, Chen, Lin, Sensors 2022).
    Method and rules: docs/method.md. Defaults are the paper's under protocol=authors.
  footer: |-
    Powered by Hydra (https://hydra.cc). Use --hydra-help for Hydra's own options.
  template: |-
    ${hydra.help.header}

    == The paper's five ablation axes (one override each; -m a,b sweeps) ==
    (a) sampling=rnd|nm1|nm2|none   class balancing (sampling.majority_size=7000)
    (b) loss=wkld|mse               WKLD or weighted MSE
    (c) cfactor=0.3|0.5             crop factor λc (58 / 94 px crops); any value in (0, 1]
    (d) decoder=base|dummy          Eq. (3) or one output neuron
    (e) beta=0|0.9|0.99|0.999       class-weight β; any value in [0, 1)

    == Configuration groups ==
    Compose your configuration from those groups (group=option)

    $APP_CONFIG_GROUPS

    == Config ==
    Override anything in the config (foo.bar=value)

    $CONFIG

    ${hydra.help.footer}
