# Feature group kgeo: the tools' motion geometry from the 76 kinematic columns, past frames only (surgact.data.kinematic_geometry)
name: kgeo
parts: [kgeo]
