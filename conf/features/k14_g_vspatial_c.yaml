# Feature group k14_g_vspatial_c (paper notation: K14 + G + VSPATIAL + C)
name: k14_g_vspatial_c
parts: [k14, g, vspatial, c]
