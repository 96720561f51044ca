# Streaming recognizer (surgact.models.recognition_stream.StreamRecognitionModule): a causal
# backbone over the trial's whole past (conf/model/shared/stream.yaml), state carried between
# windows, plus a 1 s lookahead inside each tumbling window (lookahead=0: strictly causal). How it
# trains: conf/training/recognition_stream.yaml.
defaults:
  - shared/stream@_here_
  - _self_

_target_: surgact.models.recognition_stream.StreamRecognitionModule
net:
  # a seed ensemble of StreamRecognizer members (surgact.models.stream_network.StreamEnsemble)
  _target_: surgact.models.stream_network.StreamEnsemble
  # members trained side by side (each its own loss), prediction = log of the mean of their
  # probabilities, streamed as one graph; N members: about N x the training CPU and the per-push
  # latency (1: the plain recognizer)
  n_models: 1
# online segment decoding after the model (surgact.models.decoding), parameters chosen on the
# validation trials: none | hysteresis (min duration, 0 or k-1 frames of lag) | hmm (zero lag)
# | auto (the hysteresis and hmm candidates together)
# Default: hysteresis k = 30 with 29 frames of relabelling lag, fixed (decoder_params; the choice
# validation made, docs/archive/2026-12-15_recognition_log.md); with validation trials
# (task.datamodule.val=trial|user) decoder_params=null searches the grid.
decoder: hysteresis
decoder_params: {k: 30, lag: 29}
