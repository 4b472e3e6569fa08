# The RPG DAVIS346 recordings (reference 1.2, 9.4) as the authors ran them, here NICE-SLAM on
# their frames (data.dataset: rpg; every frame RGB-D). Layout: data.path = Datasets/RPG/<recording>
# with results/frame* (grayscale, replicated to 3 channels), results/depth* (rendered from the
# recording's point cloud, value / 1000 m) and traj.txt (data/rpg.py). Run with only
# `--set data.path=Datasets/RPG/recording3`; EvenNICER: rpg/rpg_event (or rpg/rpg_event_dense).
# Decoders: NICE-SLAM's middle_fine.pt as for Replica (not published: `--set
# decoders.geometry=pretrained` for ours). A GPU is needed for useful speed.
inherit_from: events/faithful.yaml
data:
  dataset: rpg
camera:  # DAVIS346, the authors' calibration; the 8-parameter distortion is undone on colour and events
  height: 260
  width: 346
  fx: 196.71854278974607
  fy: 196.68898128242577
  cx: 172.5
  cy: 129.5
  distortion: [-0.08409333, 0.05335822, -0.00065521, -0.0001679, 0.0, 0.0, 0.0, 0.0]
  png_depth_scale: 1000.0
  crop_edge: 0
grid:
  # the authors' bound for every recording: room.ply's extent plus 3.5 m (null: estimated from
  # frame 0's depth and grown)
  bound: [[-7.0, 9.4], [-6.5, 3.6], [-9.2, 9.5]]
  middle: 0.32
  fine: 0.16
  color: 0.16
  coarse: 2.0
  use_coarse: false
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
  ignore_edge_w: 30
  ignore_edge_h: 30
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
  enabled: false
  rgbd_every: 1
output:
  dir: output/RPG/rpg
  ckpt_every: 100
  mesh_resolution: 0.04
