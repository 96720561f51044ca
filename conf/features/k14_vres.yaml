# Feature group k14_vres (paper notation: K14 + VRES)
name: k14_vres
parts: [k14, vres]
