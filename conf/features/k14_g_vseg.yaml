# Feature group k14_g_vseg (paper notation: K14 + G + VSEG)
name: k14_g_vseg
parts: [k14, g, vseg]
