# EvenNICER-SLAM on a TUM sequence at CPU size: RGB-D on every 3rd frame, the event loss on every
# frame (events.mode: default, the sparse log-intensity loss; rotation only on event-only frames).
# Events: simulate them once on the frames as this preset reads them (320x240):
#   evennicer events DATA --config tum/cpu_evennicer_tau3 --grid run
# which writes DATA/events/event_images.h5 (read by default; or set data.events_path).
# Chosen on the first frames of TUM fr1/rpy (docs/benchmarks.md, "Real data"): on event-only
# frames the tracking lr is doubled (at the RGB-D lr the rotation barely left the guess, 3.7 ->
# 4.0 degrees on frame 1, against 2.0 at 0.02), and the event weight is a fifth of the synthetic
# one, so that on RGB-D frames the event term (750-1900 at 0.025) no longer swamps the depth
# term (150-700).
inherit_from: cpu.yaml
events:
  enabled: true
  rgbd_every: 3
  weight: 0.005
  event_only_lr: 0.02
