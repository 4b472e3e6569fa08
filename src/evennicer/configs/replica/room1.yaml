# Replica room1 (reference 3.2: the config bound, equal to the marching-cubes bound).
inherit_from: replica.yaml
data:
  path: Datasets/Replica/room1
  events_path: Datasets/replica_gt_png/room1
grid:
  bound: [[-7.0, 2.8], [-4.6, 4.3], [-3.0, 2.9]]
output:
  dir: output/Replica/room1
