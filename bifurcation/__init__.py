"""Generic continuation and bifurcation engine; knows nothing of granular gases."""
