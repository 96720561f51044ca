"""What a recognizer's label of a frame may see, as result files and reports name it.

A gesture model says it with its ``causality`` attribute; the fold result, ``results.json`` and
the report rows carry it (models that do not say: nothing).
"""

from __future__ import annotations

CAUSALITY_LABELS = {
    "offline": "offline (not real time)",  # the whole trial, past and future
    "lookahead": "lookahead",  # the past and the rest of the frame's window
    "causal": "causal",  # the past only: a label per frame on arrival
}
