# The WiseAD knowledge evaluation sets: LingoQA val (all 500 questions, 2 references each),
# CARLA open-loop val, and the 500-sample zero-shot sets (explicit seed, drawn ids recorded).
name: wisead-eval
seed: 0
ratios:
  lingoqa/eval@val: 1
  carla@val: 1
