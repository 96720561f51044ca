# Feature group c (paper notation: C)
name: c
parts: [c]
