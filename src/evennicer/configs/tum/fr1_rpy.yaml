# TUM fr1/rpy (Freiburg 1 camera). The 12-frame slice lives in ../shared/data/tum_fr1_rpy_head.
inherit_from: tum.yaml
data:
  path: ../shared/data/tum_fr1_rpy_head
camera:
  height: 480
  width: 640
  fx: 517.3
  fy: 516.5
  cx: 318.6
  cy: 255.3
  distortion: [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]
