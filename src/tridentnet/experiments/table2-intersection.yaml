# Table 2 of the paper: the rasterized baseline against Graph-STPF on the IntersectionScenes-sized set.
data: intersection
paper:   # the paper's Table 2 (IntersectionScenes1.0), prior arg-max selection
  TridentNet (raster): {ade_full: 1.793062, ade_half: 0.673450, fde: 3.672231, mde: 3.728120, dac_full: 0.858367, dac_half: 0.913147}
  TridentNetV2-STPF: {ade_full: 1.511415, ade_half: 0.619056, fde: 3.087722, mde: 3.226302, dac_full: 0.898473, dac_half: 0.924834}
models:
  # the raster under its own tuned recipe (results/stability/README.md: the same seven short runs as each graph
  # model; the residual bound without the normalisation was its best spike-free candidate on both seeds)
  tridentnet: {model: tridentnet, cvae: {fusion_norm: false}, loss: {residual_clip: 3.0}}
  stpf: {model: tridentnet_v2, variant: stpf}
  # not the paper's: STPF with the transformer plan encoder (docs/decisions.md, "The transformer plan encoder")
  stpf-t: {model: tridentnet_v2, variant: stpf, graph: {encoder: transformer}}
train:
  recipe: default
  trainer: {accelerator: auto, devices: "1"}
