# Replica office4 (reference 3.2: the config bound, equal to the marching-cubes bound).
inherit_from: replica.yaml
data:
  path: Datasets/Replica/office4
  events_path: Datasets/replica_gt_png/office4
grid:
  bound: [[-3.7, 7.8], [-4.8, 6.7], [-3.7, 4.1]]
output:
  dir: output/Replica/office4
