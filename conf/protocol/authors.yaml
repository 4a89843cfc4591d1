# protocol=authors: exactly as the authors' code ran (docs/method.md §22).
# Each switch can also be flipped on its own, e.g. protocol.normalize=true.
name: authors
# crops: clipped windows padded on both sides equally (shifts clipped crops)
padding: authors
# boxes normalised by 1242x375 whatever the frame
box_norm: nominal
# crop-window centre in the authors' float32 arithmetic (one column right for some boxes)
centre: float32
# decoder focal lengths: the fixed normalised fx = 0.58, fy = 1.92 for every frame
focal: fixed
# backbone input: [0, 1] pixels, no ImageNet normalisation
normalize: false
# frozen backbone left in train mode while training: stochastic depth on
train_mode: authors
# train/valid: fold 0 of an unshuffled StratifiedKFold over the resampled list, redrawn per repeat
split: authors
# oversampling: extra copies drawn at random with replacement
oversample: random
# near-miss: Monodepth2's 3x3 SSIM dissimilarity, keeps the cars least like the minority
near_miss: authors
# class-weight counts: the pool before random downsampling (after it for near-miss)
weight_counts: authors
