# Feature group vseg (paper notation: VSEG)
name: vseg
parts: [vseg]
