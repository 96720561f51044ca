# Feature group k14 (paper notation: K14)
name: k14
parts: [k14]
