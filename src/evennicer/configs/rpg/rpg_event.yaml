# EvenNICER-SLAM on an RPG recording with the authors' settings (reference 1.2): the event PNGs
# of Datasets/RPG_event/<recording> (RGB = [pos, neg, 0]; data.events_path, default that sibling
# folder of data.path), tau = 5, lambda 0.025, s = 0.15, one 9x9 kernel, the faithful event loss
# (events/faithful.yaml, through rpg.yaml). The authors' mapping.every_frame 3 disagrees with
# their rgbd_every_frame 5 (reference 14, item 9): one tau here, mapping on every RGB-D frame.
# Their RPG Event-Net weights are not published: generator unet uses our bundled weights
# (events.weights for others). Run with only `--set data.path=Datasets/RPG/recording3`.
inherit_from: rpg.yaml
data:
  dataset: rpg_event
events:
  enabled: true
  rgbd_every: 5
  generator: unet
  weight: 0.025
  scale: 0.15
  kernel_sizes: [9]
  kernel_weights: [1.0]
mapping:
  every_frame: 5
output:
  dir: output/RPG/rpg_event
