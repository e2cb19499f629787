# The second appearance domain (the paper's Habitat transfer): same scenes and categories,
# other textures, lighting and colour statistics.
extends: cpu.yaml
store: data/cpu_alt
sim:
  domain: alt
