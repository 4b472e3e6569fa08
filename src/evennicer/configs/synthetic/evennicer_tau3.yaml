# EvenNICER-SLAM on a synthetic scene at CPU size, tau = 3 (RGB-D on frames 0, 3, 6, ...;
# mapping on every RGB-D frame). NICE-SLAM at tau = 3: the same with events.enabled=false.
inherit_from: nice.yaml
events:
  enabled: true
  rgbd_every: 3
  generator: analytic
  weight: 0.025
  scale: 0.15
mapping:
  every_frame: 3
