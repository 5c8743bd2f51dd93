# Table 1 of the paper: the rasterized baseline and the three graph encoders on the NominalScenes-sized set.
# `train` is the train command's config (`tridentnet train --print-config` writes the whole of it); each model
# adds its own keys, and the study adds data, out, cache_dir and trainer.seed.
data: nominal
paper:   # the paper's Table 1 (NominalScenes1.0), prior arg-max selection
  TridentNet (raster): {ade_full: 1.056245, ade_half: 0.336941, fde: 2.447714, mde: 2.494614, dac_full: 0.849162, dac_half: 0.934218}
  TridentNetV2-STPF: {ade_full: 0.969206, ade_half: 0.353576, fde: 2.316740, mde: 2.393168, dac_full: 0.914869, dac_half: 0.944642}
  TridentNetV2-STCPF: {ade_full: 1.131581, ade_half: 0.388303, fde: 2.717636, mde: 2.795832, dac_full: 0.905864, dac_half: 0.942408}
  TridentNetV2-PF: {ade_full: 1.365685, ade_half: 0.538815, fde: 2.852894, mde: 3.047669, dac_full: 0.892321, dac_half: 0.933054}
models:
  # the raster under its own tuned recipe (results/stability/README.md: the same seven short runs as each graph
  # model; the residual bound without the normalisation was its best spike-free candidate on both seeds)
  tridentnet: {model: tridentnet, cvae: {fusion_norm: false}, loss: {residual_clip: 3.0}}
  stpf: {model: tridentnet_v2, variant: stpf}
  # not the paper's: STPF with the transformer plan encoder (docs/decisions.md, "The transformer plan encoder")
  stpf-t: {model: tridentnet_v2, variant: stpf, graph: {encoder: transformer}}
  stcpf: {model: tridentnet_v2, variant: stcpf}
  pf: {model: tridentnet_v2, variant: pf}
train:
  recipe: default
  trainer: {accelerator: auto, devices: "1"}
