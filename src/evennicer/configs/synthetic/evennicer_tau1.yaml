# EvenNICER-SLAM on a synthetic scene at CPU size, tau = 1: RGB-D on every frame plus the event
# loss (the event loss on top of full-rate NICE-SLAM, nice.yaml).
inherit_from: nice.yaml
events:
  enabled: true
  rgbd_every: 1
  generator: analytic
  weight: 0.025
  scale: 0.15
