# Feature group k76 (paper notation: K76)
name: k76
parts: [k76]
