# EvenNICER-SLAM on a hand-held synthetic scene, tau = 5 (RGB-D on frames 0, 5, 10, ...; events
# from `evennicer events DATA --upsample 8`). Every frame starts from event odometry against the
# last RGB-D frame (events.odometry: rotation, the position held at that frame's;
# slam/event_odometry.py): the view turns 2-4 degrees per frame and reverses about every 0.6 s,
# far from the constant-speed guess. Event-only frames keep that pose (event_only_iters 0), as on
# the real sequence (tum/cpu_evennicer_tau3): chosen on room0 and room1 (docs/benchmarks.md,
# "Hard motion").
inherit_from: handheld.yaml
events:
  enabled: true
  rgbd_every: 5
  odometry: rotation
  event_only_iters: 0
