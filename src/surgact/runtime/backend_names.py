"""The names of the backends a streaming graph runs on (``surgact.runtime.backends`` runs them),
in a module of their own so that commands can offer them without importing torch."""

BACKENDS = ("eager", "export", "aoti", "onnx")
