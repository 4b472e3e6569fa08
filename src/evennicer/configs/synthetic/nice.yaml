# NICE-SLAM on a synthetic scene at CPU size, every frame RGB-D (tau = 1).
# `evennicer run synthetic/nice --set data.path=DATA/room0 --out runs/room0_nice`
inherit_from: synthetic.yaml
events:
  enabled: false
  rgbd_every: 1
