"""Live view of a run: the viser 3D twin and uPlot panels (live), served on the API origin (proxy)."""
