# Feature group k14_g_c (paper notation: K14 + G + C)
name: k14_g_c
parts: [k14, g, c]
