# Feature group vres (paper notation: VRES)
name: vres
parts: [vres]
