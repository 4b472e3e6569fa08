# NICE-SLAM with RGB-D every 5th frame (tau = 5), the paper's baseline (reference 7.5):
# 'extrapolate' = frames in between take the constant-speed pose (use events.baseline=subsample
# for the sub-sampled stream). Mapping on every RGB-D frame (every_frame = tau).
inherit_from: nice.yaml
events:
  rgbd_every: 5
  baseline: extrapolate
mapping:
  every_frame: 5
