# The WiseAD training mix (SOURCES.md 4.3: train.sh, make_supervised_data_module):
# ConcatDataset([carla x2, lingoqa x1, drama x1]). A weight is a per-epoch multiplier.
name: wisead-train
seed: 0
ratios:
  carla@train: 2
  lingoqa/action@train: 1
  lingoqa/scenery@train: 1
  drama@train: 1
