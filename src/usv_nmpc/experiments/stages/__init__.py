"""The study's stages with their figures and tables: identification (Fossen, networks, Table 4.5), sweep,
latency, velocity (Tables 4.6-4.8), position (Tables 4.9-4.11)."""
