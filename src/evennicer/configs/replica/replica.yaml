# The paper's full-size Replica settings (reference 1.1): EvenNICER-SLAM, RGB-D every 5th frame,
# 1200x680. Needs NICE-SLAM's Replica sequences and, for the original decoders, its
# middle_fine.pt at ./pretrained/ (from the pretrained/ folder of github.com/cvg/nice-slam; or
# `--set decoders.geometry=pretrained` for ours) and the authors' event PNGs (or `evennicer events`).
# NICE-SLAM at full rate: `--set events.enabled=false --set events.rgbd_every=1`. A GPU is needed
# for useful speed.
# The event loss: the faithful preset (the authors' code as it ran); keys set below win.
inherit_from: events/faithful.yaml
data:
  dataset: replica
camera:
  height: 680
  width: 1200
  fx: 600.0
  fy: 600.0
  cx: 599.5
  cy: 339.5
  png_depth_scale: 6553.5
  crop_edge: 0
grid:
  middle: 0.32
  fine: 0.16
  color: 0.16
  coarse: 2.0
  use_coarse: false  # the coarse level enters no loss and no output by default (reference 4.4)
  bound_divisible: 0.32
decoders:
  geometry: nice
  weights: pretrained/middle_fine.pt
  fourier_scale: 25.0
rendering:
  n_samples: 32
  n_surface: 16
tracking:
  iters: 10
  pixels: 200
  lr: 0.001
  rot_lr_factor: 1.0
  ignore_edge_w: 100
  ignore_edge_h: 100
  w_color: 0.5
  handle_dynamic: true
  const_speed: true
mapping:
  every_frame: 5
  iters: 60
  iters_first: 1500
  pixels: 1000
  window: 5
  keyframe_every: 50
  keyframe_selection: overlap
  ba: true
  ba_cam_lr: 0.001
  w_color: 0.2
  frustum_selection: true
  lr_first_factor: 5.0
  lr_factor: 1.0
  middle_iter_ratio: 0.4
  fine_iter_ratio: 0.6
  color_refine: true
  refine_iters: 300
  refine_outer: 5
events:
  enabled: true
  rgbd_every: 5
  generator: unet
  weight: 0.025
  scale: 0.15
output:
  ckpt_every: 500
  mesh_resolution: 0.04
