# Feature group k14_kgeo: K14 + the tools' motion geometry (kgeo, past frames only)
name: k14_kgeo
parts: [k14, kgeo]
