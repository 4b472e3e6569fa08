# Replica office3 (reference 3.2: the config bound, equal to the marching-cubes bound).
inherit_from: replica.yaml
data:
  path: Datasets/Replica/office3
  events_path: Datasets/replica_gt_png/office3
grid:
  bound: [[-6.7, 5.1], [-7.5, 4.9], [-2.8, 3.5]]
output:
  dir: output/Replica/office3
