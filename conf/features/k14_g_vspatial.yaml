# Feature group k14_g_vspatial (paper notation: K14 + G + VSPATIAL)
name: k14_g_vspatial
parts: [k14, g, vspatial]
