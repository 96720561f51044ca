# Feature group k14_kgeo_c: K14 + the tools' motion geometry (kgeo, past frames only) + C
name: k14_kgeo_c
parts: [k14, kgeo, c]
