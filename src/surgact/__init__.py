"""surgact: real-time surgical activity recognition and prediction."""

__version__ = "0.1.0"
