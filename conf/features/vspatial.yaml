# Feature group vspatial (paper notation: VSPATIAL)
name: vspatial
parts: [vspatial]
