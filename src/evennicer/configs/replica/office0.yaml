# Replica office0 (reference 3.2: the config bound, equal to the marching-cubes bound).
inherit_from: replica.yaml
data:
  path: Datasets/Replica/office0
  events_path: Datasets/replica_gt_png/office0
grid:
  bound: [[-5.5, 5.9], [-6.7, 5.4], [-4.7, 5.3]]
output:
  dir: output/Replica/office0
