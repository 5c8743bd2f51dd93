"""Datasets generated from any OSM map: drives in the true world written in the authors' layout."""
