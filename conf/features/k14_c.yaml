# Feature group k14_c (paper notation: K14 + C)
name: k14_c
parts: [k14, c]
