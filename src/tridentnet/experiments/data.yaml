# The data sets of the paper's study, built on the embedded Helsinki map with what the learning work found best
# (four times the training drives, the training drives spread over three stretched copies of the map; the test
# drives on the map as it is). Each is `tridentnet generate`'s options. Helsinki's OSM extract has traffic
# signals and crossings but no stop signs: STPF's stop/signal code carries signals only.
nominal:        # NominalScenes-sized: 2,864 test samples
  map: helsinki
  preset: nominal
  sample_every: 8
  warps: 3
  train_samples: 24512
  seed: 0
intersection:   # IntersectionScenes-sized: 1,506 test samples
  map: helsinki
  preset: intersection
  sample_every: 8
  warps: 3
  train_samples: 11696
  seed: 0
# --quick: the same pipeline on a few hundred samples and a few steps, for trying it (no numbers to keep)
quick:
  data: {samples: 400, train_samples: null, warps: 0}
  train: {trainer: {epochs: 1, limit_train_batches: 4, limit_val_batches: 2}}
# the ablations' set: the intersection set's drives exactly (same seed and generator), with the two plans'
# headings changed: the raster turned by the true heading, the plan graph by the GPS course. Each model reads
# one of the two, so each ablation changes one thing
intersection-headings:
  map: helsinki
  preset: intersection
  sample_every: 8
  warps: 3
  train_samples: 11696
  seed: 0
  raster_heading: "true"
  plan_heading: course
