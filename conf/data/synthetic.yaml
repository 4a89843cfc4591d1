# The built-in synthetic data set, KITTI-sized (opt-in: 12 000 frames, 30 GB, about an hour on
# two cores; see frames below).
# Driving scenes written in the KITTI object layout with YOLO detection files and Monodepth2
# disparity files beside them; they go through the same preparation code as real KITTI.
#   python prepare.py data=synthetic              (generates when incomplete, then prepares)
#   python -m cdr.synthetic synthetic [--root DIR] [--workers N]
# Every value below is fixed before anyone trains on the data; the generator stores them in
# <root>/params.json and refuses a folder made with other values. synthetic_demo.yaml and
# synthetic_tiny.yaml take these values and change only the size.
defaults:
  - kitti_object
  - _self_
name: synthetic
root: ${paths.cache_dir}/synthetic/${data.name}-s${data.synthetic.seed}
# the paper's box source: detections (YOLOv5x-like, confidence > 0.8)
boxes: detections
detections: ${data.root}/training/yolo
disparities: ${data.root}/training/monodepth2
splits:
  pool: [ "${data.root}/ImageSets/pool.txt" ]
  test: [ "${data.root}/ImageSets/test.txt" ]
synthetic:
  seed: 0
  # A frame holds about 5 labelled objects and 2.3 detections above 0.8 that have LIDAR
  # ground truth, so 12 000 frames give about 28 000 prepared objects: comparable to the
  # paper's pool + test (about 33 000 + 2 900), at 2.5 MB a frame (the Monodepth2 file alone
  # is 1.3 MB), 30 GB. The paper's full count would take 15 600 frames and 39 GB.
  frames: 12000
  # share of frames in ImageSets/test.txt (the paper: 1585 of 24 185 frames, 6.6 %; more here
  # so that rare classes have test objects)
  test_fraction: 0.1
  image:
    width: 1242
    height: 375
    # zlib level of the PNG encoder (fixed: the bytes depend on it)
    png_compression: 1
  camera:
    # KITTI's rectified cameras: P_i = K [I | t_i]. f, cx, cy vary a little per frame, like
    # KITTI's calibration days (f 707-721 px, cx 600-610, cy 172-182).
    focal_px: {mean: 718.0, sd: 5.0, min: 700.0, max: 730.0}
    cx_px: {mean: 607.0, sd: 4.0, min: 595.0, max: 620.0}
    cy_px: {mean: 176.0, sd: 4.0, min: 165.0, max: 188.0}
    # height of camera 0 above the road (KITTI: 1.65 m)
    height_m: {mean: 1.65, sd: 0.03, min: 1.55, max: 1.75}
    # pitch (positive: looking down, horizon above cy) and roll of the camera against the road,
    # road slope included: they move and tilt the horizon
    pitch_deg: {mean: 0.0, sd: 0.7, min: -2.5, max: 2.5}
    roll_deg: {mean: 0.0, sd: 0.3, min: -1.0, max: 1.0}
    # sd of the small rotation R0_rect (KITTI's are about 0.5 degrees)
    rectification_sd_deg: 0.4
    # camera 1 / camera 3 sit this far right of camera 0 / camera 2 (KITTI: 0.54 m)
    stereo_baseline_m: 0.537
    # camera 2 (image_2) in camera-0 coordinates: t_2 of P2 (KITTI: 0.06 m, ...)
    cam2_offset_m: [0.06, 0.0003, 0.0027]
    # velodyne origin in camera-0 coordinates (right, down, forward): 0.08 m above and 0.27 m
    # behind the camera, as on the KITTI car
    velodyne_offset_m: [-0.004, -0.076, -0.272]
    # sd of the small rotation of the velodyne's mounting
    velodyne_rotation_sd_deg: 0.3
    # IMU origin in velodyne coordinates (Tr_imu_to_velo; written, not used)
    imu_offset_m: [-0.81, 0.32, -0.80]
  road:
    # lanes in the camera's direction and oncoming (inclusive ranges)
    lanes_same: [1, 2]
    lanes_oncoming: [0, 2]
    lane_width_m: [3.0, 3.75]
    # the ego car's sideways offset from its lane centre
    ego_offset_sd_m: 0.3
    # curvature 1/radius (0.002: a 500 m bend)
    curvature_sd_per_m: 0.002
    curvature_max_per_m: 0.006
    # a parking strip along each side, with this probability
    parking_probability: 0.55
    parking_width_m: [2.0, 2.6]
    sidewalk_width_m: [1.5, 4.0]
    # tram tracks on the left (always when a tram or train is in the scene)
    track_probability: 0.08
    # lane-divider dashes (German urban: 3 m dash, 6 m gap; rural: 6 / 12)
    dash_m: [3.0, 6.0]
    gap_m: [6.0, 12.0]
    line_width_m: [0.12, 0.16]
  roadside:
    # what stands along the road behind the sidewalks, block by block
    kinds: {building: 0.4, trees: 0.3, hedge: 0.12, wall: 0.08, open: 0.1}
    block_length_m: [6.0, 30.0]
    # distance of a block from the sidewalk's outer edge
    setback_m: [0.0, 6.0]
    building_height_m: [5.0, 18.0]
    tree_height_m: [5.0, 14.0]
    hedge_height_m: [1.0, 2.5]
    wall_height_m: [0.6, 2.0]
    # street lights at the kerb
    pole_spacing_m: [25.0, 45.0]
    # along-road span of the roadside (behind the camera for the 360-degree LIDAR)
    extent_m: [-40.0, 220.0]
    # a row of trees and buildings across the view beyond the LIDAR's range
    backdrop_distance_m: [230.0, 450.0]
  objects:
    # agents per frame (Poisson mean) and their distance along the road (uniform); KITTI labels
    # reach 80 m and beyond, at ~6 labelled objects a frame
    per_frame: 9.0
    distance_m: [3.0, 110.0]
    # an agent whose nearest box corner is closer to camera 0 than this (beside the car) is
    # not placed
    min_corner_depth_m: 1.0
    placement_tries: 20
    # free space kept around each footprint
    footprint_margin_m: 0.25
    # correlation of h, w, l through a common size factor
    size_correlation: 0.6
    # sd of the heading about the zone's direction
    heading_sd_deg: 4.0
    # KITTI types with their share of the agents, label dimensions in metres (KITTI's
    # training-set means and sds for the KITTI types; Bus, Motorcycle and Train from vehicle
    # data: 12 m city buses, motorcycles with rider, single railcars), where they stand and
    # their colours. The shares are set so that the prepared detections (confidence > 0.8,
    # with LIDAR ground truth) have the paper's mix (docs/method.md §2): measured on the demo
    # preset, car 88.9 %, person 4.9 %, truck 2.8 %, bicycle 1.7 %, motorcycle 0.8 %, train
    # 0.5 %, bus 0.4 % (paper: 89.5, 4.3, 3.3, 1.8, 0.4, 0.1, 0.7). People, bicycles and
    # motorcycles are small and found less far, so they get more than that share here.
    types:
      Car:
        share: 0.8
        h: {mean: 1.53, sd: 0.14, min: 1.2, max: 2.0}
        w: {mean: 1.63, sd: 0.10, min: 1.35, max: 2.0}
        l: {mean: 3.88, sd: 0.43, min: 2.5, max: 5.3}
        zones: {lane: 0.35, oncoming: 0.15, parking: 0.5}
        palette: vehicle
      Van:
        share: 0.075
        h: {mean: 2.21, sd: 0.32, min: 1.7, max: 3.0}
        w: {mean: 1.90, sd: 0.17, min: 1.6, max: 2.4}
        l: {mean: 5.08, sd: 0.61, min: 3.9, max: 7.0}
        zones: {lane: 0.35, oncoming: 0.15, parking: 0.5}
        palette: commercial
      Truck:
        share: 0.009
        h: {mean: 3.25, sd: 0.44, min: 2.4, max: 4.1}
        w: {mean: 2.59, sd: 0.22, min: 2.2, max: 2.6}
        l: {mean: 10.1, sd: 2.8, min: 5.5, max: 17.0}
        zones: {lane: 0.5, oncoming: 0.3, parking: 0.2}
        palette: commercial
      Bus:
        share: 0.0015
        h: {mean: 3.15, sd: 0.15, min: 2.9, max: 3.4}
        w: {mean: 2.55, sd: 0.05, min: 2.45, max: 2.6}
        l: {mean: 12.0, sd: 1.5, min: 9.0, max: 18.5}
        zones: {lane: 0.6, oncoming: 0.4}
        palette: commercial
      Pedestrian:
        share: 0.05
        h: {mean: 1.76, sd: 0.11, min: 1.4, max: 2.05}
        w: {mean: 0.66, sd: 0.14, min: 0.4, max: 1.0}
        l: {mean: 0.84, sd: 0.23, min: 0.35, max: 1.3}
        zones: {sidewalk: 0.85, crossing: 0.15}
        palette: clothing
      Cyclist:
        share: 0.04
        h: {mean: 1.74, sd: 0.09, min: 1.5, max: 2.0}
        w: {mean: 0.60, sd: 0.12, min: 0.45, max: 0.9}
        l: {mean: 1.76, sd: 0.17, min: 1.45, max: 2.1}
        zones: {roadside: 0.8, sidewalk: 0.2}
        palette: vehicle
      Motorcycle:
        share: 0.015
        h: {mean: 1.55, sd: 0.1, min: 1.3, max: 1.8}
        w: {mean: 0.80, sd: 0.1, min: 0.6, max: 1.0}
        l: {mean: 2.10, sd: 0.15, min: 1.8, max: 2.5}
        zones: {lane: 0.5, oncoming: 0.2, roadside: 0.3}
        palette: vehicle
      Tram:
        share: 0.0015
        h: {mean: 3.53, sd: 0.18, min: 3.2, max: 3.9}
        w: {mean: 2.54, sd: 0.13, min: 2.3, max: 2.65}
        l: {mean: 16.1, sd: 4.9, min: 9.0, max: 30.0}
        zones: {track: 1.0}
        palette: rail
      Train:
        share: 0.0005
        h: {mean: 3.9, sd: 0.2, min: 3.5, max: 4.3}
        w: {mean: 2.9, sd: 0.06, min: 2.8, max: 3.0}
        l: {mean: 24.0, sd: 2.5, min: 18.0, max: 28.0}
        zones: {track: 1.0}
        palette: rail
  labels:
    # an agent gets a full label line when its 2D box is this tall and this many pixels of it
    # are visible; smaller or hidden ones get a DontCare line (as KITTI's annotators did)
    min_height_px: 15.0
    min_visible_px: 40
    # KITTI occlusion 0/1/2 at occluded fractions below the first / second value / above
    occlusion_levels: [0.05, 0.5]
    # more occluded than this: DontCare
    max_occluded_fraction: 0.9
  lighting:
    overcast_probability: 0.3
    sun_elevation_deg: [15.0, 65.0]
    sun_intensity: [2.8, 4.0]
    sky_intensity: [0.4, 0.65]
    exposure: [0.55, 0.8]
    # sd of the log white-balance gains
    white_balance_sd: 0.04
    # meteorological visibility (haze)
    visibility_m: [800.0, 3000.0]
    shadow_blur_px: 1.0
  camera_noise:
    # lens and sensor: Gaussian blur, read noise and shot noise (linear units), vignetting
    blur_sd_px: [0.5, 0.8]
    read_noise: [0.004, 0.008]
    shot_noise: [0.01, 0.02]
    vignetting: [0.1, 0.3]
  lidar:
    # HDL-64E: 32 upper beams from +2.0 to -8.33 degrees, 32 lower from -8.83 to -24.9
    upper_beams_deg: [-8.33, 2.0]
    lower_beams_deg: [-24.9, -8.83]
    beams_per_block: 32
    # azimuth step (HDL-64E at 10 Hz: about 0.17 degrees)
    horizontal_step_deg: 0.17
    max_range_m: 120.0
    # false: only the camera's field of view (like KITTI's velodyne_reduced); true: 360 degrees
    full_360: false
    # extra azimuth cast beyond the camera's field of view (points outside the image are
    # dropped unless full_360)
    fov_margin_deg: 2.0
    range_noise_m: 0.02
    # lost returns: everywhere, and on glass
    dropout: 0.02
    glass_dropout: 0.6
    reflectance_noise: 0.03
  detector:
    # YOLOv5x-like detections from the rendered objects. Confidence = max * sigmoid(score),
    # score = ln(box size / size_50) / size_scale - hidden fraction / hidden_scale
    # + N(0, score_sd), box size = sqrt(width * height) in pixels: small (far) and occluded
    # objects score low, so misses grow with distance and occlusion. Lines with confidence
    # below min_confidence are not written (YOLOv5's --conf-thres default, 0.25); the paper
    # keeps > 0.8 (data.conf_threshold).
    min_confidence: 0.25
    max_confidence: 0.97
    size_50_px: 15.0
    size_scale: 0.5
    hidden_scale: 0.25
    score_sd: 0.7
    # a cyclist's or motorcyclist's rider is also boxed as a person, with this probability
    rider_probability: 0.7
    # box edges move by N(0, jitter_frac * box size + jitter_px)
    jitter_frac: 0.03
    jitter_px: 0.7
    # detections of nothing (Poisson mean per frame) and their box height range
    false_positives_per_frame: 0.25
    false_positive_height_px: [12.0, 120.0]
    # COCO class a labelled type is detected as (weights)
    confusion:
      Car: {car: 0.995, truck: 0.005}
      Van: {car: 0.95, truck: 0.05}
      Truck: {truck: 0.8, car: 0.1, bus: 0.1}
      Bus: {bus: 0.9, truck: 0.1}
      Pedestrian: {person: 1.0}
      Person_sitting: {person: 1.0}
      Cyclist: {bicycle: 1.0}
      Motorcycle: {motorcycle: 0.95, bicycle: 0.05}
      Tram: {train: 0.75, bus: 0.25}
      Train: {train: 1.0}
  disparity:
    # Monodepth2 mono+stereo 1024x320 output as test_simple.py saves it: the true disparity
    # 5.4 / depth at the network's size, with a network's errors: a per-frame scale error
    # (log sd), a smooth relative depth error with sd near + per_m * depth (so errors grow
    # with distance), correlated over cells of this size (pixels of the 1024x320 map), and
    # depth edges blurred (sd in pixels) so background bleeds into object borders
    width: 1024
    height: 320
    scale_sd: 0.07
    relative_sd_near: 0.075
    relative_sd_per_m: 0.0025
    noise_cell_px: [8.0, 48.0]
    edge_blur_px: 2.0
    # the network's depth for the sky, and the farthest it gives anything else
    sky_depth_m: [40.0, 90.0]
    far_depth_m: [80.0, 110.0]
