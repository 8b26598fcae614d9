"""Maps, depth rendering and the grid cache."""
