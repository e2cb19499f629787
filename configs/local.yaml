# The local world: the CPU preset's simulator where each scene draws its own look for every
# category (every instance of a category in a scene wears it; no other scene does) and has a
# room type. Its gate, and the variants tried (sim.twin_pairs adds look-alike pairs of
# procedural meshes), are the worlds table of docs/findings.md.
extends: cpu.yaml
store: data/local
sim:
  world: local
  twin_pairs: 0  # 24 and 40 were tried: docs/findings.md
  object_scale: 1.5  # 1.0 was tried (docs/findings.md): a weaker frozen detector, (P) alike
pretrain:
  out: runs/local/detector
train:
  out: runs/local
  detector: runs/local/detector
