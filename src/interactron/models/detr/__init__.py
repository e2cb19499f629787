"""DETR in small files: backbone, position encoding, transformer, heads, matcher, criterion."""
