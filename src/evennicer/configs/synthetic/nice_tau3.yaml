# NICE-SLAM with RGB-D every 3rd frame (tau = 3), frames in between by constant-speed
# extrapolation (events.baseline=subsample for the sub-sampled stream).
inherit_from: nice.yaml
events:
  rgbd_every: 3
  baseline: extrapolate
