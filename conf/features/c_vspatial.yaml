# Feature group c_vspatial (paper notation: C + VSPATIAL)
name: c_vspatial
parts: [c, vspatial]
