# Streaming context recognizer (surgact.models.context_stream.ContextStreamModule): the streaming
# gesture recognizer's causal backbone (conf/model/shared/stream.yaml) with one block of logits
# per COMPASS state variable (n_classes, their class counts, comes from the data), for
# task=context and the context recognizer of feature part ci. How it trains:
# conf/training/context_stream.yaml.
defaults:
  - shared/stream@_here_
  - _self_

_target_: surgact.models.context_stream.ContextStreamModule
# cross-entropy class weights (count / mean count) ** -class_balance per variable (0: none)
class_balance: 0.5
