# Feature group k14_vspatial (paper notation: K14 + VSPATIAL)
name: k14_vspatial
parts: [k14, vspatial]
