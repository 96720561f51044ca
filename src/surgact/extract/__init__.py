"""Feature extractors writing the released video-feature formats (CLI-driven).

- ``surgact.extract.resnet``: ResNet50 over video frames -> ``<trial>_<Left|Right>.npy`` (V_Res).
  Needs the ``video`` extra (torchvision, av).
- ``surgact.extract.seg_pca``: segmentation masks -> shrink -> per-fold PCA -> V_Seg CSVs.

Nothing is imported here so that ``import surgact.extract`` works on a kinematics-only install.
"""

import importlib  # noqa: E402
from collections.abc import Sequence  # noqa: E402

EXTRACTORS = {"resnet": "surgact.extract.resnet", "seg-pca": "surgact.extract.seg_pca"}


def main(argv: Sequence[str]) -> int:
    """``surgact extract <resnet|seg-pca> ...``: hand the rest to that extractor's CLI."""
    argv = list(argv)
    if not argv or argv[0] not in EXTRACTORS:
        print(f"usage: surgact extract <{'|'.join(EXTRACTORS)}> [args...] (--help for each)")
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    return int(importlib.import_module(EXTRACTORS[argv[0]]).main(argv[1:]) or 0)
