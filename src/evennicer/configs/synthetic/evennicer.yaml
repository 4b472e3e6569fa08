# EvenNICER-SLAM on a synthetic scene at CPU size: RGB-D every 5th frame, the event loss on every
# frame (events from `evennicer events`, beside the scene). The event-loss keys are the schema's
# defaults (configs/events/default.yaml); see slam/event_loss.py.
inherit_from: synthetic.yaml
events:
  enabled: true
  rgbd_every: 5
mapping:
  every_frame: 5
