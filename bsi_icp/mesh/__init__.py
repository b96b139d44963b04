"""Surfaces and cages: I/O, generated meshes, cages, embeddings, HKS, closest points."""
