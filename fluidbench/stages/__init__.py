"""The pipeline's stages in order (report chapter 2): sort (cell keys, bitonic sort, reorder),
index (cell start), density, force (and integrate), field, mesh, render.

Each module holds the GPU stage and its float64 NumPy reference side by side.
"""
