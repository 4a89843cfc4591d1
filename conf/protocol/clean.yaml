# protocol=clean: the authors' defects fixed (docs/method.md §22).
name: clean
# crops: zeros where the window left the image; the box centre stays at the crop centre
padding: clean
# boxes (and focal lengths) normalised by the frame's own size
box_norm: frame
# crop-window centre computed exactly, in integers
centre: exact
# decoder focal lengths: each frame's calibration, P2[0,0]/W and P2[1,1]/H
focal: calib
# backbone input: ImageNet mean/std
normalize: true
# frozen backbone kept in eval mode: deterministic, cacheable features
train_mode: eval
# train/valid: group split by drive (raw) or frame (object split) with a fixed split seed, before resampling
split: clean
# oversampling: every minority object copied once
oversample: copy
# near-miss: Wang SSIM, keeps the cars most similar to the minority (NearMiss)
near_miss: clean
# class-weight counts: the train split after downsampling, before oversampling
weight_counts: clean
