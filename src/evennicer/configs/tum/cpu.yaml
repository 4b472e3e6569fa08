# NICE-SLAM on a TUM RGB-D sequence at CPU size (Freiburg 1 camera), every frame RGB-D.
# `evennicer run tum/cpu --set data.path=DATA/rgbd_dataset_freiburg1_rpy --out runs/rpy`
# Sizes as synthetic/synthetic.yaml (16 + 8 samples, tracking 30 x 200 px, mapping every 5th frame
# 30 x 1000 px, our pretrained decoders), frames at 320x240, first frame 300 iterations (600 kept a
# user waiting minutes before the first frame). No grid.bound: it starts from frame 0's depth and
# grows with the map. Depth beyond 3.5 m is dropped: the end of Kinect v1's practical range, and its
# noise grows with the square of the depth; the colour grid is 4 cm, not NICE-SLAM's 8, so that the
# floor's texture pins the pose along the floor (docs/design.md, "The TUM presets drop depth").
# Each frame keeps the mean of its second half's iterates, not the lowest-loss one: 200 pixels
# per iteration make the lowest loss a matter of the pixel draw (tracking.best_pose: average;
# cpu_evennicer_tau3 keeps its events.best_pose, pre_step, which overrides it).
inherit_from: fr1_rpy.yaml
data:
  path: ../shared/data/tum_fr1_rpy_300
camera:
  resize: [240, 320]
  depth_max: 3.5
grid:
  color: 0.04
decoders:
  geometry: pretrained
  fourier_scale: 5.0
rendering:
  n_samples: 16
  n_surface: 8
tracking:
  iters: 30
  pixels: 200
  best_pose: average
mapping:
  every_frame: 5
  iters: 30
  iters_first: 300
  pixels: 1000
  window: 5
  keyframe_every: 50
  refine_iters: 100
  refine_outer: 5
  w_occupancy: 0.2
  occupancy_softness: 0.015
output:
  ckpt_every: 50
  mesh_resolution: 0.04
