# rpg/rpg_event with d = 4 event images per frame interval (the authors' "density4" configs,
# which still named rpg_event; reference 1.2, 9.4): events from
# Datasets/RPG_event/<recording>_density4, poses of every dense instant from
# <data.path>/traj_density4.txt, RGB-D on every 4th (dense) frame. tau counts dense frames and
# must be a multiple of d (the original used frame t // d's images as placeholders wherever its
# tau was not): 20 = the RGB-D frames of rpg/rpg_event (every 5th recorded frame).
# Run with only `--set data.path=Datasets/RPG/recording3`.
inherit_from: rpg_event.yaml
data:
  dataset: rpg_event_dense
  density: 4
events:
  rgbd_every: 20
mapping:
  every_frame: 20
output:
  dir: output/RPG/rpg_event_dense
