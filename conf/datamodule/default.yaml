# docs/method.md: batch 512
batch_size: 512
# batch size of validation and test (null: batch_size)
eval_batch_size: null
num_workers: 0
pin_memory: false
# [clean] the train/valid group split's own seed: repeats with other seeds keep the split
split_seed: 0
# augment minority-class training samples (docs/method.md); false turns it off
augment: true
