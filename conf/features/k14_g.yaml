# Feature group k14_g (paper notation: K14 + G)
name: k14_g
parts: [k14, g]
