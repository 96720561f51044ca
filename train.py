"""Thin composition root: `python train.py features=k14_c_vspatial` from the repository root."""

from surgact.train import main

if __name__ == "__main__":
    main()
