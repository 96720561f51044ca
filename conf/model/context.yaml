# The recognition model (TCN -> transformer encoder, model=recognition's settings) with one block
# of logits per COMPASS state variable: n_classes, their class counts, comes from the data.
defaults:
  - recognition
  - _self_
