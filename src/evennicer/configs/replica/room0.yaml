# Replica room0 (reference 3.2: the config bound, equal to the marching-cubes bound).
inherit_from: replica.yaml
data:
  path: Datasets/Replica/room0
  events_path: Datasets/replica_gt_png/room0
grid:
  bound: [[-2.9, 8.9], [-3.2, 5.5], [-3.5, 3.3]]
output:
  dir: output/Replica/room0
