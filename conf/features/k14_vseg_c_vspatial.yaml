# Feature group k14_vseg_c_vspatial (paper notation: K14 + VSEG + C + VSPATIAL)
name: k14_vseg_c_vspatial
parts: [k14, vseg, c, vspatial]
