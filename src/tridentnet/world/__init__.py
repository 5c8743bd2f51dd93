"""The true world behind a coarse OSM map: displaced road geometry and its semantic raster."""
