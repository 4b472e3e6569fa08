# EvenNICER-SLAM on a synthetic scene at CPU size, tau = 5: RGB-D on frames 0, 5, 10, ...,
# the event loss on every frame (events from `evennicer events DATA`). Same code, decoders and
# mapping as the NICE-SLAM baseline nice_tau5.yaml, which it inherits.
# The event-loss keys are the schema's defaults (configs/events/default.yaml); the paper's loss:
# `inherit_from: [synthetic/evennicer_tau5.yaml, events/paper.yaml]` (or events/faithful.yaml).
# `evennicer run synthetic/evennicer_tau5 --set data.path=DATA/room0 --out runs/room0_ev5`
inherit_from: nice_tau5.yaml
events:
  enabled: true
  rgbd_every: 5
  generator: analytic
  weight: 0.025
  scale: 0.15       # 320x180 -> 48x27 event render (the paper's s)
