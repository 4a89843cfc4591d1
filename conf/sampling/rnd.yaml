# random downsampling of the cars to majority_size, every minority class oversampled x2
strategy: rnd
# cars kept over train + valid (docs/method.md: 7000; train gets about 5600, valid 1400)
majority_size: 7000
# minority classes are oversampled to this many times their count
oversample_factor: 2
# near-miss neighbours per car (KN = min(kn, minority crops))
kn: 10
valid_fraction: 0.2
# near-miss scoring device: auto (cuda when there is one), cpu, cuda
device: auto
# learning curves (experiment=learning_curve, needs protocol=clean): train on this many of the
# train split's objects, whole frames drawn by datamodule.split_seed (smaller sets lie inside
# larger ones; the valid split stays whole); null: all of them
train_objects: null
