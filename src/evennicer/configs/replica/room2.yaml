# Replica room2 (reference 3.2: the config bound, equal to the marching-cubes bound).
inherit_from: replica.yaml
data:
  path: Datasets/Replica/room2
  events_path: Datasets/replica_gt_png/room2
grid:
  bound: [[-4.3, 9.5], [-6.7, 5.2], [-6.4, 4.2]]
output:
  dir: output/Replica/room2
