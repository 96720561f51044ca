# Feature group k14_c_vspatial (paper notation: K14 + C + VSPATIAL)
name: k14_c_vspatial
parts: [k14, c, vspatial]
