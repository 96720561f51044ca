# Feature group k38 (paper notation: K38)
name: k38
parts: [k38]
