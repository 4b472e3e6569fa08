# EvenNICER-SLAM on a TUM sequence at CPU size: RGB-D on every 3rd frame, events on every frame.
# Events: simulate them once on the frames as this preset reads them (320x240):
#   evennicer events DATA --config tum/cpu_evennicer_tau3 --grid run
# which writes DATA/events/event_images.h5 (read by default; or set data.events_path).
# Every frame starts from event odometry against the last RGB-D frame (events.odometry: rotation,
# slam/event_odometry.py; the position is held at that frame's): hand-held rotation changes by
# degrees between frames, more than the map-based losses can recover from a constant-speed guess.
# Event-only frames keep that pose (event_only_iters 0): the map-based event loss moved them off
# it and the run diverged (docs/design.md, event odometry). On RGB-D frames the event term's
# weight is a fifth of the synthetic one, so that it does not swamp the depth term.
inherit_from: cpu.yaml
events:
  enabled: true
  rgbd_every: 3
  weight: 0.005
  odometry: rotation
  event_only_iters: 0
