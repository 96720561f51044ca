"""Applying finished runs: ``surgact predict`` (new recordings) and ``surgact evaluate``
(another data root), without training."""
