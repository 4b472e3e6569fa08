# TUM RGB-D (NICE-SLAM's tum.yaml values; grids at 0.16 / 0.08 m).
data:
  dataset: tum
  tum_max_dt: 0.02
camera:
  png_depth_scale: 5000.0
  crop_edge: 8
grid:
  middle: 0.16
  fine: 0.08
  color: 0.08
tracking:
  lr: 0.01
  rot_lr_factor: 0.2
  pixels: 5000
  iters: 200
  ignore_edge_w: 20
  ignore_edge_h: 20
mapping:
  every_frame: 1
  window: 10
  pixels: 5000
