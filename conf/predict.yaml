# python predict.py ckpt=<checkpoint or run folder> images=<file or folder>
#     detections=<YOLO txt folder> | labels=<KITTI label_2 folder> | boxes=<JSON file or folder>
#     calib=<KITTI calib file or folder> | fx=<pixels> [fy=<pixels>]
# Writes <stem>.json, <stem>.csv and <stem>.png per image and summary.json into `out`.
defaults:
  - _self_
  - paths: default
  - hydra: default

task_name: predict
# a .ckpt file, or a run folder (its checkpoints/best.ckpt, else last.ckpt)
ckpt: ???
# an image file, a folder of .png/.jpg images, or a list of files
images: ???
# one box source (none: frames are written without objects)
# folder of YOLO text files <stem>.txt (cls cx cy w h conf, normalised; detect.py --save-txt --save-conf)
detections: null
# folder of KITTI label_2 files <stem>.txt
labels: null
# a JSON file {"<image name or stem>": [{"box": [x1, y1, x2, y2], "class": "car", "conf": 0.9}, ...]}
# or a folder of <stem>.json files (the JSON files this command writes are accepted too)
boxes: null
# detections: keep confidences strictly above this (the paper's YOLOv5x threshold)
conf_threshold: 0.8
# intrinsics: a KITTI calibration file (P2 or P_rect_02) for all frames, or a folder of <stem>.txt
calib: null
# or the focal lengths in pixels of the images as given (fy defaults to fx)
fx: null
fy: null
# where the outputs go (default: this run's folder, logs/predict/runs/<time>)
out: ${paths.output_dir}
# draw the PNG pictures
draw: true
# exit code 1 on any problem (a frame or box left out), not only when no frame was written
strict: false
device: cpu
# torch intra-op threads (null: torch's default)
threads: null
