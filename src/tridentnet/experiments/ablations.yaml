# Ablations on the IntersectionScenes-sized set, each against its base run of Table 2 (the same recipe and
# seed 0): is the raster baseline's DAC failure the IMU's heading drift; does STPF need its map and its plan;
# is the plan graph better turned by its matched OSM waypoint (the paper's) or by the GPS course.
# A model may name its own data set (data.yaml); the study trains `seeds` seeds of each.
data: intersection
seeds: 1
models:
  tridentnet-true-heading: {model: tridentnet, data: intersection-headings, cvae: {fusion_norm: false},
                            loss: {residual_clip: 3.0}}   # the raster's own recipe, as in Table 2
  stpf-plan-only: {model: tridentnet_v2, variant: stpf, inputs: plan}
  stpf-map-only: {model: tridentnet_v2, variant: stpf, inputs: map}
  stpf-gps-course: {model: tridentnet_v2, variant: stpf, data: intersection-headings}
base:   # the run of table2-intersection each ablation is compared with
  tridentnet-true-heading: tridentnet
  stpf-plan-only: stpf
  stpf-map-only: stpf
  stpf-gps-course: stpf
train:
  recipe: default
  trainer: {accelerator: auto, devices: "1"}
