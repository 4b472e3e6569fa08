"""Scene model: feature grids, decoders, trilinear lookup."""
