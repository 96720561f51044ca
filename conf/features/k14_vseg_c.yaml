# Feature group k14_vseg_c (paper notation: K14 + VSEG + C)
name: k14_vseg_c
parts: [k14, vseg, c]
