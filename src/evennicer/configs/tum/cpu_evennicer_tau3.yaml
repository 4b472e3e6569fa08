# EvenNICER-SLAM on a TUM sequence at CPU size: RGB-D on every 3rd frame, the event loss on every
# frame. Events: simulate them once on the frames as this preset reads them (320x240):
#   evennicer events DATA --config tum/cpu_evennicer_tau3 --grid run
# which writes DATA/events/event_images.h5 (read by default; or set data.events_path).
inherit_from: cpu.yaml
events:
  enabled: true
  rgbd_every: 3
