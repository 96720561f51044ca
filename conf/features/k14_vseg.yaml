# Feature group k14_vseg (paper notation: K14 + VSEG)
name: k14_vseg
parts: [k14, vseg]
