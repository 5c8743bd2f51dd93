"""Datasets in the authors' layout: reading segments, the plan graph, targets, the processed cache, the loader."""
