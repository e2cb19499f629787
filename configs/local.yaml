# The local world: the CPU preset's simulator where each scene draws its own look for every
# category (every instance of a category in a scene wears it; no other scene does) and has a
# room type, with 24 look-alike pairs of procedural meshes added (73 categories). It is the
# world issue 40's gate is measured on; docs/findings.md has its rows.
extends: cpu.yaml
store: data/local
sim:
  world: local
  twin_pairs: 24
pretrain:
  out: runs/local/detector
train:
  out: runs/local
  detector: runs/local/detector
