# Your own event camera + RGB-D rig (README, "Your own event camera + RGB-D rig"): a DAVIS346 beside
# the colour camera of a RealSense D435, EvenNICER with RGB-D on every 3rd frame at CPU size. The
# values are ILLUSTRATIVE, of the right kind for such a rig, not a calibration: put your own
# (Kalibr, OpenCV). Conventions (docs/config.md, "An event camera beside the RGB-D camera"):
# p_rgb = T_rgb_event p_event (both OpenCV cameras), t_rgb = t_event + time_offset.
# Frames: the TUM layout that `evennicer events rig.bag` writes into rig_dataset/ (depth PNGs at
# 5000 per metre). Run from the folder holding rig_dataset/:
#   evennicer run rig/example --out runs/rig   (or a copy of this file with your values)
inherit_from: tum/cpu_evennicer_tau3.yaml   # RGB-D every 3rd frame, 320x240, event odometry
data:
  dataset: tum
  path: rig_dataset
  events_path: rig_dataset/events/events.h5   # or the bag itself (data.events_topic: its topic)
camera:                      # the D435 colour camera at 640x480, depth aligned to it
  height: 480
  width: 640
  fx: 615.0
  fy: 615.0
  cx: 319.5
  cy: 239.5
  distortion: []
  png_depth_scale: 5000.0
  depth_max: 4.0             # m; the D435's depth noise grows fast beyond
event_camera:                # the DAVIS346, about 4.5 cm to the right of the colour camera
  calib: null                # or a YAML file holding an event_camera section like this one
  height: 260
  width: 346
  fx: 255.0
  fy: 255.0
  cx: 172.5
  cy: 129.5
  distortion_model: radtan   # OpenCV k1 k2 p1 p2 k3 (plumb_bob); equidistant: Kalibr's 4
  distortion: [-0.35, 0.14, 0.0005, -0.0003, 0.0]
  T_rgb_event:               # rotated 1 degree about y, 45 mm right, 2 mm up, 4 mm behind
    - [0.9998477, 0.0, 0.0174524, 0.045]
    - [0.0, 1.0, 0.0, -0.002]
    - [-0.0174524, 0.0, 0.9998477, -0.004]
    - [0.0, 0.0, 0.0, 1.0]
  time_offset: -0.004        # s: the DAVIS clock runs 4 ms ahead of the RealSense's
  hot_pixels: [[42, 17], [301, 220]]   # [x, y] of pixels that fire without light
  hot_pixel_factor: 20.0     # also drop pixels with over 20x the median event count
  warp_depth: rgbd           # events reach the colour grid through the last RGB-D frame's depth
  plane_depth: 2.0           # m, for pixels without depth
